//! `Env::step` (observation, reward, checks) and `Recorder::record` allocate nothing.
//! This test binary counts the heap allocations of the current thread.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::Path;

use native::envs::{self, MujocoEnv};
use native::record::Recorder;

struct Counting;

thread_local! {
    static ALLOCS: Cell<usize> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCS.with(|c| c.set(c.get() + 1));
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCS.with(|c| c.set(c.get() + 1));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations() -> usize {
    ALLOCS.with(|c| c.get())
}

#[test]
fn stepping_and_recording_do_not_allocate() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/mjcf");
    for name in MujocoEnv::ALL {
        let mut env = envs::make(name, &dir, 1).unwrap();
        let mut rec = Recorder::for_episode(env.as_ref());
        let action = vec![0.3f32; name.act_dim()];
        let bad = vec![0.3f32; name.act_dim() + 1];
        env.reset(5);
        rec.start(env.as_ref());
        let before = allocations();
        let mut total = 0.0;
        for _ in 0..envs::EPISODE_LEN {
            let s = env.step(&action).unwrap();
            total += s.reward + f64::from(s.obs[0]);
            let (r, t) = (s.reward, s.terminated);
            rec.record(env.as_ref(), &action, r, t);
        }
        // Rejecting a bad action does not allocate either.
        assert!(env.step(&bad).is_err());
        let used = allocations() - before;
        assert!(total.is_finite());
        assert_eq!(
            used, 0,
            "{name}: {used} allocations in one episode of steps"
        );
        assert_eq!(rec.steps(), envs::EPISODE_LEN);
        // Sanity check of the counter itself.
        let v = vec![1u8; 100];
        assert!(allocations() > before, "the counter must see allocations");
        drop(v);
    }
}
