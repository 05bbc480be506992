//! How the native frames carry numbers, as `dbc/crawler.dbc` scales its signals. The bridge's
//! configured speed limit is checked against `MAX_ABS_RAD_S` whatever the protocol, so this leaf
//! is shared by `config` and `native`.

/// Velocity resolution of both frames [rad/s per count].
pub const RAD_S_PER_LSB: f32 = 0.001;
/// Largest velocity a frame can carry [rad/s].
pub const MAX_ABS_RAD_S: f32 = i16::MAX as f32 * RAD_S_PER_LSB;
/// Motor current resolution of the feedback frame [A per count].
pub const AMPS_PER_LSB: f32 = 0.01;
