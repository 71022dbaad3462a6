//! The default burn backends: what the crate's tests, examples and the command line use when
//! they name no other.

/// The default CPU backend.
pub type Cpu = burn_flex::Flex;
/// The default CPU backend with first-order autodiff.
pub type CpuAutodiff = burn::backend::Autodiff<burn_flex::Flex>;
