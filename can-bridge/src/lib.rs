//! Track commands to motor controllers over CAN.
