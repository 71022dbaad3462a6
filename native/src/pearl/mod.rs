//! Offline PEARL (Rakelly et al., 2019), the task-inference baseline of the MACAW paper
//! (appendix, Table 3): a context encoder infers a latent task variable z from a task's
//! transitions, and a SAC learner conditioned on z acts; offline, every step draws its
//! context and batches from the fixed per-task buffers.
//!
//! In place so far: the task posterior ([`posterior`]), the context encoder ([`encoder`])
//! and the regression targets of the learner ([`targets`]). The SAC learner conditioned on
//! z, training, evaluation and fine-tuning are still to come (issue: Offline PEARL).

pub mod encoder;
pub mod posterior;
pub mod targets;
