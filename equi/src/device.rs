//! Choosing the compute device, and loading CUDA support at run time.
//!
//! The default install (deploy/setup.sh) is PyTorch's slim CPU footprint: its
//! `libtorch_cuda.so` cannot load without cuBLAS/cuDNN, so binaries do not link it. When a GPU
//! is asked for, [`Device::resolve`] `dlopen`s `libtorch_cuda.so` — found through this binary's
//! RUNPATH or `LD_LIBRARY_PATH` — before torch queries CUDA for the first time; its static
//! initialisers then register the CUDA backend.
//!
//! ```
//! let device = equi::device::Device::resolve(equi::device::DeviceRequest::Cpu).unwrap();
//! assert_eq!(device.tch(), tch::Device::Cpu);
//! ```

use std::ffi::{CStr, CString};
use std::str::FromStr;
use std::sync::OnceLock;

/// What the user asked for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DeviceRequest {
    /// CUDA device 0 if it can be loaded, else the CPU.
    Auto,
    Cpu,
    /// CUDA device 0, or an error that says why not.
    Cuda,
}

impl FromStr for DeviceRequest {
    type Err = DeviceError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "auto" => Ok(DeviceRequest::Auto),
            "cpu" => Ok(DeviceRequest::Cpu),
            "cuda" => Ok(DeviceRequest::Cuda),
            other => Err(DeviceError::UnknownDevice(other.to_owned())),
        }
    }
}

/// Why no device of the requested kind is available.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DeviceError {
    #[error("unknown device '{0}': expected auto, cpu or cuda")]
    UnknownDevice(String),
    /// libtorch_cuda.so (or a library it needs) could not be loaded.
    #[error(
        "CUDA support could not be loaded: {0}. On a GPU machine, run `deploy/setup.sh --cuda` \
         (installs cuBLAS/cuDNN into .venv), or point LD_LIBRARY_PATH at a full PyTorch 2.11 torch/lib"
    )]
    CudaLibrary(String),
    /// The library loaded but torch sees no GPU.
    #[error("libtorch_cuda loaded but torch sees no CUDA device (driver missing or no GPU)")]
    NoGpu,
}

/// A resolved compute device.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Device(tch::Device);

impl Device {
    pub fn resolve(request: DeviceRequest) -> Result<Device, DeviceError> {
        match request {
            DeviceRequest::Cpu => Ok(Device(tch::Device::Cpu)),
            DeviceRequest::Cuda => cuda().map(Device),
            DeviceRequest::Auto => Ok(Device(cuda().unwrap_or(tch::Device::Cpu))),
        }
    }

    pub fn tch(self) -> tch::Device {
        self.0
    }

    pub fn is_cuda(self) -> bool {
        self.0.is_cuda()
    }
}

fn cuda() -> Result<tch::Device, DeviceError> {
    load_cuda_library()?;
    if tch::Cuda::is_available() {
        Ok(tch::Device::Cuda(0))
    } else {
        Err(DeviceError::NoGpu)
    }
}

/// Loads `libtorch_cuda.so` once per process; later calls return the first outcome.
pub fn load_cuda_library() -> Result<(), DeviceError> {
    static LOADED: OnceLock<Result<(), DeviceError>> = OnceLock::new();
    LOADED
        .get_or_init(|| {
            let name = CString::new("libtorch_cuda.so")
                .map_err(|e| DeviceError::CudaLibrary(e.to_string()))?;
            // SAFETY: dlopen with a valid NUL-terminated name; RTLD_GLOBAL so the CUDA kernels'
            // registrations see libtorch_cpu's symbols. The handle is intentionally never closed.
            let handle = unsafe { libc::dlopen(name.as_ptr(), libc::RTLD_NOW | libc::RTLD_GLOBAL) };
            if handle.is_null() {
                // SAFETY: dlerror returns a thread-local C string or null right after a failure.
                let msg = unsafe { libc::dlerror() };
                let msg = if msg.is_null() {
                    "dlopen failed".to_owned()
                } else {
                    // SAFETY: non-null pointer from dlerror points to a NUL-terminated string.
                    unsafe { CStr::from_ptr(msg) }
                        .to_string_lossy()
                        .into_owned()
                };
                return Err(DeviceError::CudaLibrary(msg));
            }
            Ok(())
        })
        .clone()
}

/// Makes glibc keep the memory of freed CPU tensors for the next ones instead of handing it
/// back to the kernel, and returns whether every setting took (false off glibc).
///
/// By default glibc unmaps each large block when it is freed and trims the heap's free top, so
/// every SGD step pays page faults to zero fresh pages for its activations: a third of the
/// learner's CPU time was kernel time. Call it once, before the first tensor and before other
/// threads allocate. On an AVX2 CPU a D4 n_hidden 16 forward+backward at batch 64 then ran
/// 1.2-1.4x faster, and whole SGD steps on the learner's thread ~1.3x (docs/BENCHMARKS.md),
/// for a few hundred MiB more resident memory.
pub fn keep_freed_cpu_memory() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        const MIB: libc::c_int = 1 << 20;
        // 32 MiB is the largest fixed mmap threshold glibc accepts; blocks above it are still
        // mapped, the pad and the trim threshold keep the rest in the heap. One arena: the
        // heaps glibc gives other threads (the learner's SGD thread) are capped at 64 MiB and
        // grow and shrink at every step.
        let settings = [
            (libc::M_ARENA_MAX, 1),
            (libc::M_MMAP_THRESHOLD, 32 * MIB),
            (libc::M_TOP_PAD, 256 * MIB),
            (libc::M_TRIM_THRESHOLD, 1024 * MIB),
        ];
        // SAFETY: mallopt only changes allocator parameters; it validates the value itself.
        settings
            .iter()
            .all(|&(param, value)| unsafe { libc::mallopt(param, value) } == 1)
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Kind, Tensor};

    #[test]
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    fn glibc_takes_every_memory_setting() {
        assert!(keep_freed_cpu_memory());
        // Still allocating and freeing tensors larger than the mmap threshold afterwards.
        for _ in 0..3 {
            let t = Tensor::ones([9 << 20], (Kind::Float, tch::Device::Cpu));
            assert_eq!(t.sum(Kind::Float).double_value(&[]), f64::from(9 << 20));
        }
    }

    #[test]
    fn requests_parse_and_unknown_ones_are_named() {
        assert_eq!("cuda".parse::<DeviceRequest>(), Ok(DeviceRequest::Cuda));
        let err = "gpu".parse::<DeviceRequest>().unwrap_err().to_string();
        assert!(err.contains("'gpu'"), "{err}");
    }

    #[test]
    fn auto_falls_back_to_a_working_cpu() {
        let device = Device::resolve(DeviceRequest::Auto).unwrap();
        // A 3x3 kernel that is 1 at the centre copies its input: libtorch really runs here.
        let x = Tensor::randn([1, 1, 8, 8], (Kind::Float, device.tch()));
        let k = Tensor::zeros([1, 1, 3, 3], (Kind::Float, device.tch()));
        let _ = k.narrow(2, 1, 1).narrow(3, 1, 1).fill_(1.0);
        let y = x.conv2d(&k, None::<Tensor>, [1, 1], [1, 1], [1, 1], 1);
        let diff = (&y - &x).abs().max().double_value(&[]);
        assert!(
            diff < 1e-6,
            "conv with a centre kernel changed the input by {diff}"
        );
    }

    #[test]
    fn cuda_without_its_libraries_is_a_clear_error_not_a_crash() {
        match Device::resolve(DeviceRequest::Cuda) {
            Ok(device) => assert!(device.is_cuda()),
            Err(e) => assert!(e.to_string().contains("CUDA"), "{e}"),
        }
    }
}
