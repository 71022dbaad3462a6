//! Sharing work between the cores (native targets): the two halves of a meta-step or an
//! adaptation run as a [`rayon`] join ([`halves`]), and the large kernels inside them split
//! into two parts with [`join`]. A part is only taken by the other core when that core has
//! nothing else to do (the other half is finished, or waiting for the advantages): work
//! stealing balances the halves without deciding anything in advance. The parts are fixed by
//! the sizes alone, and each is computed the same way wherever it runs, so results never
//! depend on the scheduling. On wasm (one thread) everything runs in order on the caller's
//! thread.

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
pub(crate) fn map_largest_first<T: Sync, U: Send>(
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

/// The giving end of a hand-off between the two halves of [`halves`].
pub struct Give<T>(std::sync::mpsc::SyncSender<T>);

impl<T> Give<T> {
    /// Hands `v` to the other half. A closed hand-off means the other half ended early (it
    /// reports why).
    pub fn give(self, v: T) {
        let _ = self.0.send(v);
    }
}

/// The taking end of a hand-off between the two halves of [`halves`].
pub struct Take<T>(std::sync::mpsc::Receiver<T>);

impl<T> Take<T> {
    /// The value the other half gives, waiting for it (and running other parts of the pool's
    /// work meanwhile, see [`receive`]).
    pub fn take(self) -> T {
        receive(&self.0).expect("the value half sends advantages")
    }
}

/// The two halves of a meta-step or an adaptation (value, then policy) as the sides of a
/// [`join`] on the pool ([`on_pool`]), with `K` hand-offs from the first to the second: the
/// first gives each value once, the second takes them. With two cores the second half
/// starts at once on the other core, and a core whose half waits or is finished takes parts
/// of the other's work; on one thread the first half runs first, and each hand-off holds its
/// value until the second takes it.
pub fn halves<T: Send, RA: Send, RB: Send, const K: usize>(
    first: impl FnOnce([Give<T>; K]) -> RA + Send,
    second: impl FnOnce([Take<T>; K]) -> RB + Send,
) -> (RA, RB) {
    let (gives, takes): (Vec<_>, Vec<_>) = (0..K)
        .map(|_| {
            let (send, recv) = std::sync::mpsc::sync_channel(1);
            (Give(send), Take(recv))
        })
        .unzip();
    let (Ok(gives), Ok(takes)) = (gives.try_into(), takes.try_into()) else {
        unreachable!("K hand-offs each way");
    };
    on_pool(|| join(move || first(gives), move || second(takes)))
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
    fn halves_hand_over_every_value_in_order() {
        let (a, b) = halves(
            |[x, y]: [Give<i32>; 2]| {
                x.give(1);
                y.give(2);
                "first"
            },
            |[x, y]: [Take<i32>; 2]| x.take() * 10 + y.take(),
        );
        assert_eq!((a, b), ("first", 12));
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
