//! Run-time backend choice. Burn 0.22 has no backend type parameter: a `Device` picks it.

use burn::tensor::Device;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BackendChoice {
    Flex,
    #[cfg(feature = "ndarray")]
    NdArray,
    /// The first CUDA GPU (feature `cuda`; nothing requires it).
    #[cfg(feature = "cuda")]
    Cuda,
}

impl BackendChoice {
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "flex" => Some(Self::Flex),
            #[cfg(feature = "ndarray")]
            "ndarray" => Some(Self::NdArray),
            #[cfg(feature = "cuda")]
            "cuda" => Some(Self::Cuda),
            _ => None,
        }
    }

    pub fn device(self) -> Device {
        match self {
            Self::Flex => Device::flex(),
            #[cfg(feature = "ndarray")]
            #[allow(deprecated)]
            Self::NdArray => Device::ndarray(),
            #[cfg(feature = "cuda")]
            Self::Cuda => Device::cuda(0),
        }
    }

    /// The backends this build has, for error messages and `--help`.
    pub fn available() -> Vec<&'static str> {
        #[allow(unused_mut)]
        let mut v = vec!["flex"];
        #[cfg(feature = "ndarray")]
        v.push("ndarray");
        #[cfg(feature = "cuda")]
        v.push("cuda");
        v
    }
}

/// The default CPU device (flex), never chosen implicitly by compile-time priority.
pub fn cpu_device() -> Device {
    Device::flex()
}
