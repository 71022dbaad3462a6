//! The host engine: the MACAW meta-objective, its exact meta-gradient and adaptation computed on
//! host arrays with a small reverse-mode tape ([`tape`]) instead of burn's autodiff.
//!
//! It is the same mathematics as the burn implementation ([`crate::meta`], [`crate::adapt`]),
//! operation for operation, which stays in the crate as the reference: the tests check that
//! both give the same losses, adapted parameters and meta-gradients. What makes it faster:
//! no per-operation dispatch or locking, matrix products with explicit strides (no
//! transposed copies), the weight transforms as products with all tasks at once (one pass over
//! W^wt per product, in kernels of their own: [`skinny`]), and the value and policy halves of
//! a meta-step on two cores that share the large kernels by work stealing ([`parallel`]). In
//! adaptation, which needs no gradients, the parts that wait for nothing else (each layer's
//! step, the weight gradients, the two forward passes of the advantages) run outside the tape
//! as whole parts for either core ([`direct`]), and a layer's step reads its W^wt once, by
//! blocks of columns ([`column_blocks`]).

pub mod adapt;
pub mod column_blocks;
pub mod direct;
pub mod graph;
pub mod kernels;
pub mod meta;
pub mod parallel;
pub mod skinny;
pub mod tape;

pub use adapt::{AdaptedThetas, HostModel};
pub use graph::HostTasks;
pub use meta::{meta_gradient, meta_gradient_factored, CachedWz, FastMetaGradient, TensorGrad};
