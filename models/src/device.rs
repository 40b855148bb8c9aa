//! Run-time backend choice. Burn 0.22 has no backend type parameter: a `Device` picks it.

use burn::tensor::Device;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BackendChoice {
    Flex,
    #[cfg(feature = "ndarray")]
    NdArray,
}

impl BackendChoice {
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "flex" => Some(Self::Flex),
            #[cfg(feature = "ndarray")]
            "ndarray" => Some(Self::NdArray),
            _ => None,
        }
    }

    pub fn device(self) -> Device {
        match self {
            Self::Flex => Device::flex(),
            #[cfg(feature = "ndarray")]
            #[allow(deprecated)]
            Self::NdArray => Device::ndarray(),
        }
    }
}

/// The default CPU device (flex), never chosen implicitly by compile-time priority.
pub fn cpu_device() -> Device {
    Device::flex()
}
