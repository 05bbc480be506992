//! End-to-end tests of the whole chain live in tests/tests/.
