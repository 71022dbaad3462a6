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

/// `f` of every item, in order, computed as parts that the cores share: the items are taken
/// largest first (by `costs`), the first on the caller's core and the rest where another core
/// is free, so that each core works through whole items. Each item is computed the same way
/// wherever it runs.
pub fn map_largest_first<T: Sync, U: Send>(
    items: &[T],
    costs: &[usize],
    f: impl Fn(&T) -> U + Sync,
) -> Vec<U> {
    assert_eq!(items.len(), costs.len(), "one cost per item");
    let mut order: Vec<usize> = (0..items.len()).collect();
    order.sort_by_key(|&i| std::cmp::Reverse(costs[i]));
    let mut results: Vec<Option<U>> = (0..items.len()).map(|_| None).collect();
    for (i, u) in map_in_turn(&order, &|&i| (i, f(&items[i]))) {
        results[i] = Some(u);
    }
    results
        .into_iter()
        .map(|u| u.expect("every item computed"))
        .collect()
}

/// `f` of every item: the first here, the rest as one part for another core.
fn map_in_turn<T: Sync, U: Send>(items: &[T], f: &(impl Fn(&T) -> U + Sync)) -> Vec<U> {
    match items {
        [] => Vec::new(),
        [one] => vec![f(one)],
        [first, rest @ ..] => {
            let (a, mut b) = join(|| f(first), || map_in_turn(rest, f));
            b.insert(0, a);
            b
        }
    }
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

    #[test]
    fn map_largest_first_gives_every_result_in_order() {
        let items: Vec<usize> = (0..7).collect();
        let costs = [3, 9, 1, 4, 4, 0, 7];
        let squares = on_pool(|| map_largest_first(&items, &costs, |&i| i * i));
        assert_eq!(squares, vec![0, 1, 4, 9, 16, 25, 36]);
        assert!(map_largest_first(&[] as &[usize], &[], |&i| i).is_empty());
    }
}
