//! The GPU backend (feature `wgpu`): burn-wgpu's cube backend on the adapter wgpu picks
//! (Vulkan on Linux and Windows, Metal on macOS, WebGPU in a browser).
//!
//! Meta-steps on this backend run burn's implementation ([`crate::meta::Engine::Tensor`]):
//! the host engine works on host arrays only. Kernel fusion is left out on purpose: burn-fusion
//! 0.21 miscomputed a one-column matrix product followed by an element-wise operation (the
//! value head's shape) in our tests.
//!
//! burn-wgpu panics when no adapter exists; [`adapter`] asks wgpu first, so callers can stop
//! with a message that names the problem instead.

use crate::error::MacawError;

/// The GPU backend: f32 floats, no fusion.
pub type Gpu = burn_wgpu::Wgpu<f32, i32, u32>;

/// A device of the GPU backend.
pub type GpuDevice = burn_wgpu::WgpuDevice;

/// What wgpu found: the adapter the default [`GpuDevice`] will use.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct AdapterDescription {
    /// The adapter's name, e.g. `llvmpipe (LLVM 15.0.6, 256 bits)` or a GPU's product name.
    pub name: String,
    /// Discrete, integrated, virtual, CPU (a software driver such as lavapipe) or other.
    pub device_type: String,
    /// The graphics API: Vulkan, Metal, Dx12, BrowserWebGpu, ...
    pub backend: String,
    /// The driver and its version, where the platform reports them.
    pub driver: String,
}

impl std::fmt::Display for AdapterDescription {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} ({}, {}", self.name, self.device_type, self.backend)?;
        if !self.driver.is_empty() {
            write!(f, ", {}", self.driver)?;
        }
        write!(f, ")")
    }
}

/// The graphics API burn-wgpu uses on this platform (its `AutoGraphicsApi`).
fn platform_backend() -> wgpu::Backends {
    if cfg!(target_family = "wasm") {
        wgpu::Backends::BROWSER_WEBGPU
    } else if cfg!(target_os = "macos") {
        wgpu::Backends::METAL
    } else {
        wgpu::Backends::VULKAN
    }
}

/// The adapter that the default GPU device would use, or an error that says none exists
/// and what to install. Blocks (natively) while wgpu enumerates the adapters; in a browser
/// use [`init_async`].
#[cfg(not(target_family = "wasm"))]
pub fn adapter() -> Result<AdapterDescription, MacawError> {
    futures_lite::future::block_on(adapter_async())
}

/// [`adapter`] without blocking.
pub(crate) async fn adapter_async() -> Result<AdapterDescription, MacawError> {
    let backends = platform_backend();
    let instance = wgpu::Instance::new(wgpu::InstanceDescriptor {
        backends,
        ..wgpu::InstanceDescriptor::new_without_display_handle()
    });
    let options = wgpu::RequestAdapterOptions {
        power_preference: wgpu::PowerPreference::HighPerformance,
        force_fallback_adapter: false,
        compatible_surface: None,
    };
    let found = instance.request_adapter(&options).await;
    let adapter = found.map_err(|e| {
        let hint = if cfg!(target_family = "wasm") {
            "this browser offers WebGPU but no adapter (Chromium without a GPU needs \
             --enable-unsafe-webgpu); adapt on the CPU instead"
        } else {
            "install a driver (on Debian a software Vulkan driver is `apt-get install \
             mesa-vulkan-drivers libvulkan1`) or train on the CPU"
        };
        MacawError::Device(format!("no GPU adapter for {backends:?} ({e}); {hint}"))
    })?;
    let info = adapter.get_info();
    let driver = [info.driver.as_str(), info.driver_info.as_str()]
        .iter()
        .filter(|s| !s.is_empty())
        .copied()
        .collect::<Vec<_>>()
        .join(" ");
    Ok(AdapterDescription {
        name: info.name,
        device_type: format!("{:?}", info.device_type),
        backend: format!("{:?}", info.backend),
        driver,
    })
}

/// Sets up the default GPU device without blocking, after checking that an adapter exists,
/// and returns it with its adapter. In a browser this must run (and finish) before any
/// tensor is made on the device; natively the device also sets itself up on first use.
/// Call it once: a second set-up of the same device is refused by burn's runtime.
pub async fn init_async() -> Result<(GpuDevice, AdapterDescription), MacawError> {
    let description = adapter_async().await?;
    let device = GpuDevice::default();
    burn_wgpu::init_setup_async::<burn_wgpu::graphics::AutoGraphicsApi>(
        &device,
        Default::default(),
    )
    .await;
    Ok((device, description))
}

/// The default GPU device, after checking that an adapter exists.
#[cfg(not(target_family = "wasm"))]
pub fn device() -> Result<GpuDevice, MacawError> {
    adapter()?;
    Ok(GpuDevice::default())
}
