//! Sharing work between the cores (native targets): the two halves of a meta-step run as a
//! [`rayon`] join, and the large kernels inside them split into two parts with [`join`]. A
//! part is only taken by the other core when that core has nothing else to do (the other
//! half is finished, or waiting for the advantages): work stealing balances the halves
//! without deciding anything in advance. The parts are fixed by the sizes alone, and each is
//! computed the same way wherever it runs, so results never depend on the scheduling.
//! On wasm (one thread) everything runs in order on the caller's thread.

/// Runs `a` and `b`, in parallel when the caller is a worker of the pool and another worker
/// is idle, else one after the other (`a` first).
pub fn join<A, B, RA, RB>(a: A, b: B) -> (RA, RB)
where
    A: FnOnce() -> RA + Send,
    B: FnOnce() -> RB + Send,
    RA: Send,
    RB: Send,
{
    #[cfg(not(target_family = "wasm"))]
    if rayon::current_thread_index().is_some() {
        return rayon::join(a, b);
    }
    (a(), b())
}

/// Runs `f` on a worker of the pool, so that the [`join`]s inside it can share the work (on
/// wasm: on the caller's thread).
pub fn on_pool<T: Send>(f: impl FnOnce() -> T + Send) -> T {
    #[cfg(not(target_family = "wasm"))]
    if rayon::current_thread_index().is_none() {
        return rayon::scope(|_| f());
    }
    f()
}

/// Receives from `rx`, running other parts of the pool's work while nothing has arrived.
/// `None` when the sender is gone.
pub fn receive<T>(rx: &std::sync::mpsc::Receiver<T>) -> Option<T> {
    #[cfg(not(target_family = "wasm"))]
    if rayon::current_thread_index().is_some() {
        loop {
            match rx.try_recv() {
                Ok(v) => return Some(v),
                Err(std::sync::mpsc::TryRecvError::Disconnected) => return None,
                Err(std::sync::mpsc::TryRecvError::Empty) => {
                    if rayon::yield_now() != Some(rayon::Yield::Executed) {
                        std::thread::yield_now();
                    }
                }
            }
        }
    }
    rx.recv().ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn join_runs_both_and_receive_waits_for_the_value() {
        let (tx, rx) = std::sync::mpsc::sync_channel(1);
        let (a, b) = on_pool(|| {
            join(
                move || {
                    tx.send(41).unwrap();
                    1
                },
                move || receive(&rx).map(|v| v + 1),
            )
        });
        assert_eq!((a, b), (1, Some(42)));
        let (tx, rx) = std::sync::mpsc::sync_channel::<i32>(1);
        drop(tx);
        assert_eq!(on_pool(move || receive(&rx)), None);
    }
}
