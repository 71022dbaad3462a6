//! Adaptation on the GPU through WebGPU (feature `webgpu`), beside the CPU host engine.
//!
//! [`init_webgpu`] sets up burn-wgpu on the browser's adapter once; a [`GpuAdapter`] holds a
//! loaded [`MacawPolicy`]'s model on the GPU (with its initial layer states) and adapts it with
//! burn's implementation of the inner loop ([`macaw_core::TensorAdapter`]). A browser allows
//! no blocking read-back from the GPU, so adaptation returns a promise of an
//! [`AdaptedPolicy`]; [`MacawPolicy::use_adapted`] makes it the policy that acts, on the CPU
//! (one action is far too small a job for a GPU).

use std::cell::RefCell;
use std::rc::Rc;

use macaw_core::gpu::{self, Gpu, GpuDevice};
use macaw_core::{Actor, HostBatch, MacawModel, Params, TensorAdapter};

#[cfg(target_family = "wasm")]
use crate::{arrays_batch, batch_file, episodes_batch, Episodes};
use crate::{check_batch, clock, MacawPolicy, WebError, WebResult};

#[cfg(target_family = "wasm")]
use wasm_bindgen::prelude::*;

/// The set-up GPU: not started, under way, or done with its device and adapter.
enum Setup {
    None,
    Pending,
    Ready(GpuDevice, String),
}

thread_local! {
    static SETUP: RefCell<Setup> = const { RefCell::new(Setup::None) };
}

/// Whether the JavaScript global has `navigator.gpu` (natively: true, wgpu asks the driver).
fn has_webgpu() -> bool {
    #[cfg(target_family = "wasm")]
    {
        let get = |obj: &JsValue, key: &str| {
            js_sys::Reflect::get(obj, &JsValue::from_str(key)).unwrap_or(JsValue::UNDEFINED)
        };
        let navigator = get(&js_sys::global().into(), "navigator");
        !navigator.is_undefined() && !get(&navigator, "gpu").is_undefined()
    }
    #[cfg(not(target_family = "wasm"))]
    true
}

/// The browser's own words for its WebGPU adapter (`GPUAdapterInfo`: vendor, architecture,
/// device, description), where it gives any.
async fn browser_adapter_info() -> Option<String> {
    #[cfg(target_family = "wasm")]
    {
        use wasm_bindgen::JsCast;
        let get = |obj: &JsValue, key: &str| {
            js_sys::Reflect::get(obj, &JsValue::from_str(key)).unwrap_or(JsValue::UNDEFINED)
        };
        let gpu = get(&get(&js_sys::global().into(), "navigator"), "gpu");
        let request: js_sys::Function = get(&gpu, "requestAdapter").dyn_into().ok()?;
        let promise: js_sys::Promise = request.call0(&gpu).ok()?.dyn_into().ok()?;
        let adapter = wasm_bindgen_futures::JsFuture::from(promise).await.ok()?;
        if adapter.is_null() || adapter.is_undefined() {
            return None;
        }
        let info = get(&adapter, "info");
        let words: Vec<String> = ["vendor", "architecture", "device", "description"]
            .iter()
            .filter_map(|k| get(&info, k).as_string())
            .filter(|w| !w.is_empty())
            .collect();
        (!words.is_empty()).then(|| words.join(" "))
    }
    #[cfg(not(target_family = "wasm"))]
    None
}

/// Sets up WebGPU for adaptation, once, and returns the adapter's description (e.g.
/// `google swiftshader (Other, BrowserWebGpu)` for Chromium's software adapter). Later calls return the same
/// description. Rejects with a clear message where the browser has no WebGPU or no adapter,
/// which is the page's cue to stay on the CPU.
#[cfg_attr(target_family = "wasm", wasm_bindgen(js_name = initWebGpu))]
pub async fn init_webgpu() -> WebResult<String> {
    crate::init();
    let busy = SETUP.with(|s| match &*s.borrow() {
        Setup::Ready(_, name) => Some(Ok(name.clone())),
        Setup::Pending => Some(Err(WebError::new(
            "WebGPU set-up is already under way: await the first initWebGpu()",
        ))),
        Setup::None => None,
    });
    if let Some(done) = busy {
        return done;
    }
    if !has_webgpu() {
        return Err(WebError::new(
            "this browser has no WebGPU (navigator.gpu is missing); adapt on the CPU",
        ));
    }
    SETUP.with(|s| *s.borrow_mut() = Setup::Pending);
    match gpu::init_async().await {
        Ok((device, description)) => {
            let mut name = description.to_string();
            if description.name.is_empty() {
                // wgpu leaves the name of a browser's adapter empty; GPUAdapterInfo says more.
                if let Some(info) = browser_adapter_info().await {
                    name = format!(
                        "{info} ({}, {})",
                        description.device_type, description.backend
                    );
                }
            }
            SETUP.with(|s| *s.borrow_mut() = Setup::Ready(device, name.clone()));
            Ok(name)
        }
        Err(e) => {
            SETUP.with(|s| *s.borrow_mut() = Setup::None);
            Err(WebError::new(format!("cannot use WebGPU: {e}")))
        }
    }
}

/// The device and adapter set up by [`init_webgpu`].
fn ready_device() -> WebResult<(GpuDevice, String)> {
    SETUP.with(|s| match &*s.borrow() {
        Setup::Ready(device, name) => Ok((device.clone(), name.clone())),
        _ => Err(WebError::new(
            "WebGPU is not set up: await initWebGpu() before making a GpuAdapter",
        )),
    })
}

/// An adapted policy, made by a [`GpuAdapter`]; hand it to [`MacawPolicy::use_adapted`].
#[cfg_attr(target_family = "wasm", wasm_bindgen)]
pub struct AdaptedPolicy {
    actor: Actor,
    env_id: String,
    adapt_ms: f64,
}

#[cfg_attr(target_family = "wasm", wasm_bindgen)]
impl AdaptedPolicy {
    /// Milliseconds the adaptation took: upload of the batch, the steps on the GPU and the
    /// read-back of the adapted policy.
    #[cfg_attr(target_family = "wasm", wasm_bindgen(getter = adaptMs))]
    pub fn adapt_ms(&self) -> f64 {
        self.adapt_ms
    }
}

#[cfg_attr(target_family = "wasm", wasm_bindgen)]
impl MacawPolicy {
    /// Makes a policy adapted on the GPU the current one (acting stays on the CPU); returns
    /// its adaptation time in milliseconds. Throws if it was adapted from another model.
    #[cfg_attr(target_family = "wasm", wasm_bindgen(js_name = useAdapted))]
    pub fn use_adapted(&mut self, adapted: &AdaptedPolicy) -> WebResult<f64> {
        let info = self.info();
        if adapted.env_id != info.env_id
            || adapted.actor.obs_dim() != info.obs_dim
            || adapted.actor.act_dim() != info.act_dim
        {
            return Err(WebError(format!(
                "the adapted policy is of another model ({}, sizes {}/{}); this one is {} ({}/{})",
                adapted.env_id,
                adapted.actor.obs_dim(),
                adapted.actor.act_dim(),
                info.env_id,
                info.obs_dim,
                info.act_dim
            )));
        }
        self.actor = adapted.actor.clone();
        self.adapted = true;
        self.adapt_ms = adapted.adapt_ms;
        Ok(self.adapt_ms)
    }
}

/// A model on the GPU, ready to be adapted again and again.
#[cfg_attr(target_family = "wasm", wasm_bindgen)]
pub struct GpuAdapter {
    inner: Rc<TensorAdapter<Gpu>>,
    adapter_name: String,
}

impl GpuAdapter {
    #[cfg(target_family = "wasm")]
    fn info(&self) -> &macaw_core::model::ModelInfo {
        &self.inner.model().info
    }

    /// Adapts on a host batch (checked first) and returns the adapted policy.
    pub async fn adapt_host(&self, batch: HostBatch) -> WebResult<AdaptedPolicy> {
        adapt_on(self.inner.clone(), batch).await
    }
}

/// Adapts `adapter`'s model on `batch` (checked first); owns its inputs, as a promise must.
async fn adapt_on(adapter: Rc<TensorAdapter<Gpu>>, batch: HostBatch) -> WebResult<AdaptedPolicy> {
    check_batch(&adapter.model().info, &batch)?;
    let start = clock::now_ms();
    let actor = adapter.adapt(&batch).await?;
    Ok(AdaptedPolicy {
        actor,
        env_id: adapter.model().info.env_id.clone(),
        adapt_ms: clock::now_ms() - start,
    })
}

/// A promise of the adapted policy of `batch` (rejected with the error of a bad batch).
#[cfg(target_family = "wasm")]
fn promise(adapter: &Rc<TensorAdapter<Gpu>>, batch: WebResult<HostBatch>) -> js_sys::Promise {
    let adapter = adapter.clone();
    wasm_bindgen_futures::future_to_promise(async move {
        let adapted = adapt_on(adapter, batch?).await?;
        Ok(JsValue::from(adapted))
    })
}

#[cfg_attr(target_family = "wasm", wasm_bindgen)]
impl GpuAdapter {
    /// Puts the model of `policy` on the GPU set up by `initWebGpu()` (which must have
    /// finished). Throws if it has not.
    #[cfg_attr(target_family = "wasm", wasm_bindgen(constructor))]
    pub fn new(policy: &MacawPolicy) -> WebResult<GpuAdapter> {
        let (device, adapter_name) = ready_device()?;
        let model = policy.adapter.model();
        let on_gpu = MacawModel::<Gpu> {
            info: model.info.clone(),
            layout: model.layout.clone(),
            params: Params::from_host(&model.layout, &model.params.to_host(), &device),
        };
        Ok(Self {
            inner: Rc::new(TensorAdapter::new(on_gpu, &device)),
            adapter_name,
        })
    }

    /// The WebGPU adapter in use.
    #[cfg_attr(target_family = "wasm", wasm_bindgen(getter = adapterName))]
    pub fn adapter_name(&self) -> String {
        self.adapter_name.clone()
    }
}

#[cfg(target_family = "wasm")]
#[wasm_bindgen]
impl GpuAdapter {
    /// `MacawPolicy.adapt` on the GPU: a promise of an [`AdaptedPolicy`].
    pub fn adapt(
        &self,
        obs: &[f32],
        actions: &[f32],
        mc_return: &[f32],
        terminal_obs: &[f32],
        terminal_discount: &[f32],
    ) -> js_sys::Promise {
        let batch = arrays_batch(
            self.info(),
            [obs, actions, mc_return, terminal_obs, terminal_discount],
        );
        promise(&self.inner, Ok(batch))
    }

    /// `MacawPolicy.adaptBatchFile` on the GPU: a promise of an [`AdaptedPolicy`].
    #[wasm_bindgen(js_name = adaptBatchFile)]
    pub fn adapt_batch_file(&self, bytes: &[u8], task: usize) -> js_sys::Promise {
        let info = self.info();
        let batch = batch_file::read(bytes, task, info.obs_dim, info.act_dim);
        promise(&self.inner, batch)
    }

    /// `MacawPolicy.adaptEpisodes` on the GPU: a promise of an [`AdaptedPolicy`].
    #[wasm_bindgen(js_name = adaptEpisodes)]
    pub fn adapt_episodes(
        &self,
        obs: &[f32],
        actions: &[f32],
        rewards: &[f32],
        last_obs: &[f32],
        lengths: &[u32],
        terminated: &[u8],
    ) -> js_sys::Promise {
        let batch = episodes_batch(
            self.info(),
            Episodes {
                obs,
                actions,
                rewards,
                last_obs,
                lengths,
                terminated,
            },
        );
        promise(&self.inner, batch)
    }
}
