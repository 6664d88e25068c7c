//! export: float checkpoint → quantized, checksummed policy blob.

pub use policy_core::OBS_DIM;

#[cfg(test)]
mod tests {
    #[test]
    fn reexports_architecture() {
        assert_eq!(super::OBS_DIM, 28);
    }
}
