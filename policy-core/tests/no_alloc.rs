//! `from_blob` and 10,000 steps allocate nothing: counted by a global allocator that
//! tallies every allocation made on the calling thread.

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use policy_core::{Head, Policy, PolicyState};

struct Counting;

thread_local! {
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
}

// SAFETY: forwards to `System` unchanged; the counter is a const-initialised
// thread-local `Cell`, which never allocates.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations() -> u64 {
    ALLOCS.with(Cell::get)
}

#[test]
fn from_blob_and_10000_steps_allocate_nothing() {
    for name in [
        "deployed-int8.blob",
        "deployed-f32.blob",
        "end_to_end-int8.blob",
        "behaviours-int8.blob",
    ] {
        let blob = common::read(name);
        // Inputs prepared before counting starts.
        let mut rng = common::Rng::new(3);
        let obs: Vec<[f32; 28]> = (0..64)
            .map(|_| std::array::from_fn(|_| (rng.normal() * 0.5) as f32))
            .collect();
        let noise = [0.3f32, -0.2, 0.1, 0.0, 0.5];

        let before = allocations();
        let policy = Policy::from_blob(&blob).unwrap();
        let mut state = PolicyState::new();
        let mut acc = 0.0f32;
        for i in 0..10_000 {
            let o = &obs[i % obs.len()];
            let out = if i.is_multiple_of(2) {
                policy.step(&mut state, o)
            } else {
                policy.step_with_noise(&mut state, o, &noise)
            };
            acc += out.unwrap().action[0];
            if i % 50 == 49 {
                state.reset();
            }
        }
        let head = if policy.has_head(Head::EndToEnd) {
            Head::EndToEnd
        } else {
            Head::Grasp
        };
        acc += policy
            .head_action(head, &obs[0], Some(&noise))
            .unwrap()
            .action[1];
        let after = allocations();

        assert!(acc.is_finite());
        assert_eq!(
            after - before,
            0,
            "{name}: allocations during from_blob + 10,000 steps"
        );
    }
}

#[test]
fn counter_sees_allocations_on_this_thread() {
    // Guards against a counter that never counts.
    let before = allocations();
    let v = std::hint::black_box(vec![1u8; 100]);
    assert!(allocations() > before);
    drop(v);
}
