//! policy-core: the no_std policy runtime (network definition, kernels, blob decoder).
#![no_std]
#![forbid(unsafe_code)]

/// Length of the policy input: observation (25) ++ desired goal (3).
pub const OBS_DIM: usize = 28;

#[cfg(test)]
mod tests {
    #[test]
    fn input_is_observation_plus_goal() {
        assert_eq!(super::OBS_DIM, 25 + 3);
    }
}
