//! The left-right mirror through the robot's x-z plane, and the symmetric policy built on it.
//!
//! The task is symmetric: a start with the sphere at p is the mirror image of the start at -p
//! (D1 <-> D5, D2 <-> D4), and the mirror of an action swaps the tracks ([`Action::mirrored`]).
//! A [`Symmetry::Mirror`] network has learned one half only and answers the other half in the
//! mirror, so it behaves the same on both sides by construction.

use serde::{Deserialize, Serialize};

use crate::action::{Action, N_ACTIONS};
use crate::observation::OBS_LEN;

/// Observation fields that change sign in the mirror: y, vy, roll, yaw, roll rate, yaw rate and
/// p, as indices into [`crate::Observation::to_array`].
pub const MIRRORED_FIELDS: [usize; 7] = [1, 4, 6, 8, 9, 11, 12];

/// +1 or -1 per observation field: the field's value in the mirror is its value times this.
const MIRROR_SIGN: [f32; OBS_LEN] = {
    let mut sign = [1.0; OBS_LEN];
    let mut k = 0;
    while k < MIRRORED_FIELDS.len() {
        sign[MIRRORED_FIELDS[k]] = -1.0;
        k += 1;
    }
    sign
};

/// Index of p (`entry_p_m`) in [`crate::Observation::to_array`].
pub const ENTRY_P_FIELD: usize = 12;

/// A stack of raw observations (oldest to newest) seen in the mirror, in place.
pub fn mirror_stack(stack: &mut [f32]) {
    for (i, value) in stack.iter_mut().enumerate() {
        *value = mirror_input(i, *value);
    }
}

/// Per-field signs of a stack seen as it is (all +1) or in the mirror.
pub fn input_signs(mirrored: bool) -> &'static [f32; OBS_LEN] {
    const UNCHANGED: [f32; OBS_LEN] = [1.0; OBS_LEN];
    if mirrored { &MIRROR_SIGN } else { &UNCHANGED }
}

/// Network input `i` of a stack (raw value `value`) seen in the mirror; exact (a sign change).
pub fn mirror_input(i: usize, value: f32) -> f32 {
    value * MIRROR_SIGN[i % OBS_LEN]
}

/// Per-action values seen in the mirror: entry `a` is `values[a.mirrored()]`.
pub fn mirror_actions<T: Copy>(values: [T; N_ACTIONS]) -> [T; N_ACTIONS] {
    Action::ALL.map(|a| values[a.mirrored().index()])
}

/// Which inputs a network was trained on; stored in the weights file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Symmetry {
    /// Every input as it is.
    #[default]
    None,
    /// Only inputs whose newest p is <= 0 (the sphere on the robot's right or centre). An input
    /// with p > 0 is fed in the mirror and the Q-values are mirrored back.
    Mirror,
}

impl Symmetry {
    /// Whether this network takes `stack` (raw, oldest to newest) in the mirror.
    pub fn mirrors(self, stack: &[f32]) -> bool {
        self == Symmetry::Mirror && stack.chunks_exact(OBS_LEN).last().is_some_and(|newest| newest[ENTRY_P_FIELD] > 0.0)
    }

    /// Turns `stack` into the input the network was trained on, in place; true if it mirrored.
    pub fn canonicalise(self, stack: &mut [f32]) -> bool {
        let mirrored = self.mirrors(stack);
        if mirrored {
            mirror_stack(stack);
        }
        mirrored
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stack_with_p(entry_p_m: f32) -> [f32; 2 * OBS_LEN] {
        core::array::from_fn(|i| if i % OBS_LEN == ENTRY_P_FIELD { entry_p_m } else { i as f32 + 1.0 })
    }

    #[test]
    fn mirror_negates_the_lateral_fields_only() {
        let mut stack = stack_with_p(0.03);
        mirror_stack(&mut stack);
        for (i, &v) in stack.iter().enumerate() {
            let raw = stack_with_p(0.03)[i];
            let expected = if MIRRORED_FIELDS.contains(&(i % OBS_LEN)) { -raw } else { raw };
            assert_eq!(v, expected, "input {i}");
        }
    }

    #[test]
    fn mirror_symmetry_mirrors_positive_p_only() {
        for (p, mirrored) in [(0.03, true), (0.0, false), (-0.03, false)] {
            let mut stack = stack_with_p(p);
            assert_eq!(Symmetry::Mirror.canonicalise(&mut stack), mirrored, "p = {p}");
            assert!(stack[OBS_LEN + ENTRY_P_FIELD] <= 0.0);
            let mut unchanged = stack_with_p(p);
            assert!(!Symmetry::None.canonicalise(&mut unchanged));
            assert_eq!(unchanged, stack_with_p(p));
        }
    }

    #[test]
    fn mirrored_actions_swap_the_tracks() {
        let values: [usize; N_ACTIONS] = core::array::from_fn(|a| a);
        let image = mirror_actions(values);
        assert_eq!(image[Action::SpinCcw.index()], Action::SpinCw.index());
        assert_eq!(image[Action::Forward.index()], Action::Forward.index());
        assert_eq!(mirror_actions(image), values);
    }
}
