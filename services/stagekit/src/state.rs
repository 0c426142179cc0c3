//! The navigation half's state inside [`NavSolution::state`].
//!
//! Layout (version [`STATE_VERSION`]): the [`NavigationState`] words of
//! [`NavigationState::to_words`] in row-major order of the 8 × 8 array, `state_len` =
//! [`NavigationState::WORDS`], the rest zero. The attitude stage reads it for its frame-rate
//! feedback; a restarted navigation stage resumes from it bit-exactly.

use ins_messages::{NAV_STATE_WORDS, NavSolution};
use ins_navmath::NavigationState;

/// Version of the layout of [`NavSolution::state`] written here.
pub const STATE_VERSION: u32 = 1;

const _: () = assert!(NavigationState::WORDS <= NAV_STATE_WORDS);

/// Writes `state` into the solution's `state`, `state_len` and `state_version`.
pub fn encode(state: &NavigationState, sol: &mut NavSolution) {
    let words = state.to_words();
    sol.state = [[0.0; 8]; 8];
    for (i, w) in words.iter().enumerate() {
        sol.state[i / 8][i % 8] = *w;
    }
    sol.state_len = NavigationState::WORDS as u32;
    sol.state_version = STATE_VERSION;
}

/// Reads the navigation state back; `None` if the solution carries none of this version.
pub fn decode(sol: &NavSolution) -> Option<NavigationState> {
    if sol.state_version != STATE_VERSION || sol.state_len as usize != NavigationState::WORDS {
        return None;
    }
    let mut words = [0.0; NavigationState::WORDS];
    for (i, w) in words.iter_mut().enumerate() {
        *w = sol.state[i / 8][i % 8];
    }
    Some(NavigationState::from_words(&words))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_version_check() {
        let st = NavigationState {
            t: 12.5,
            q_en: [0.5, -0.5, 0.5, 0.5],
            v_n: [1.0, 2.0, 3.0],
            h: 150.0,
            prev_dv_n: [1e-3, 2e-3, 3e-3],
            vert_accel_corr: 1e-4,
            h_aid: 149.0,
            t_aid: f64::NEG_INFINITY,
            h_hold: 148.0,
            height_held: 1.0,
        };
        let mut sol = NavSolution::default();
        encode(&st, &mut sol);
        assert_eq!(decode(&sol), Some(st));
        sol.state_version = 99;
        assert_eq!(decode(&sol), None);
    }
}
