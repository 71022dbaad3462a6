//! The host engine: the MACAW meta-objective, its exact meta-gradient and adaptation computed on
//! host arrays with a small reverse-mode tape ([`tape`]) instead of burn's autodiff.
//!
//! It is the same mathematics as the tensor engine on burn ([`crate::meta`], [`crate::adapt`]),
//! operation for operation; the tensor engine serves the GPU, the peers and the baselines, and
//! the tests check that both give the same losses, adapted parameters and meta-gradients. What makes it faster:
//! no per-operation dispatch or locking, matrix products with explicit strides (no
//! transposed copies), the weight transforms as products with all tasks at once (one pass over
//! W^wt per product, in kernels of their own: [`skinny`]), and the value and policy halves of
//! a meta-step on two cores that share the large kernels by work stealing ([`parallel`]). In
//! adaptation, which needs no gradients, the parts that wait for nothing else (each layer's
//! step, the weight gradients, the two forward passes of the advantages) run outside the tape
//! as whole parts for either core (`direct`), and a layer's step reads its W^wt once, by
//! blocks of columns ([`column_blocks`]).
//!
//! The files, the first six each the twin of the burn file of the same name:
//! - [`batch`]: task minibatches in host memory and as constants on the tape.
//! - [`layers`]: layer and MLP states, one SGD step of them, the target network's soft update.
//! - [`nets`]: forward and backward passes, the value function and the policy mean.
//! - [`losses`]: the losses and their output gradients, AWR weights, bootstrapped returns.
//! - [`adapt`]: the inner loop (advantages, value and policy steps) and [`HostModel`].
//! - [`meta`]: the meta-objective's two halves, how they combine, the meta-gradient.
//! - [`graph`]: the [`graph::Graph`] all of these are methods of (a tape with the parameters).
//! - [`tape`]: the reverse-mode tape; [`kernels`] and [`skinny`]: the matrix kernels;
//!   [`simd4`]: the kernels of the browser build (wasm SIMD).
//! - `direct`, [`column_blocks`]: adaptation's parts outside the tape; [`parallel`]: how
//!   the two cores share the work; `allocator`: glibc's allocator tuned for the engine's
//!   large arrays ([`crate::tune_allocator`]).

pub mod adapt;
pub(crate) mod allocator;
pub mod batch;
pub mod column_blocks;
pub(crate) mod direct;
pub mod graph;
pub mod kernels;
pub mod layers;
pub mod losses;
pub mod meta;
pub mod nets;
pub mod parallel;
pub mod simd4;
pub mod skinny;
pub mod tape;

pub use adapt::{AdaptedThetas, HostModel};
pub use batch::HostTasks;
pub use meta::{meta_gradient, meta_gradient_factored, CachedWz, FastMetaGradient, TensorGrad};
