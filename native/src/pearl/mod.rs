//! Offline PEARL (Rakelly et al., 2019), the task-inference baseline of the MACAW paper
//! (appendix, Table 3): a context encoder infers a latent task variable z from a task's
//! transitions, and a SAC learner conditioned on z acts; offline, every step draws its
//! context and batches from the fixed per-task buffers.
//!
//! The parts, in the data's order: the context rows and the encoder ([`encoder`]), the task
//! posterior ([`posterior`]), the learner's regression targets ([`targets`]) and the
//! learner itself ([`learner`]), offline training on per-task buffers with periodic
//! evaluation ([`train`]), the trained agent that infers z and acts ([`agent`]), and online
//! fine-tuning after inference ([`finetune`]). The learner has two implementations: burn's
//! autodiff ([`learner`]) and the host engine ([`host`], the default), one type over both in
//! [`engine`].

pub mod agent;
pub mod encoder;
pub mod engine;
pub mod finetune;
pub mod host;
pub mod learner;
pub mod posterior;
pub mod targets;
pub mod train;
