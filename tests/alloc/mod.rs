//! A counting global allocator for the allocation tests. Only allocations on threads that
//! switched counting on are counted (a thread-local switch), so that other threads — the
//! test harness, rayon's workers, iceoryx2's — cannot disturb the count.
//!
//! A test file installs it with `mod alloc;` (the `#[global_allocator]` below then holds
//! for that test binary only).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;

thread_local! {
    /// Whether allocations on this thread are counted (const-initialised: reading it
    /// never allocates).
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    /// This thread's allocations and bytes: tests that count side by side each count
    /// their own thread only.
    static ALLOCATIONS: Cell<(usize, usize)> = const { Cell::new((0, 0)) };
}

fn count(size: usize) {
    if COUNTING.try_with(|c| c.get()).unwrap_or(false) {
        let _ = ALLOCATIONS.try_with(|n| {
            let (a, b) = n.get();
            n.set((a + 1, b + size));
        });
    }
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count(layout.size());
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count(new_size);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Allocations and bytes counted so far on this thread.
pub fn totals() -> (usize, usize) {
    ALLOCATIONS.with(Cell::get)
}

/// Switches counting on this thread on or off; returns the previous setting.
pub fn set_counting(on: bool) -> bool {
    COUNTING.with(|c| c.replace(on))
}

/// Allocations and bytes that `f` makes on this thread.
#[allow(dead_code)]
pub fn counted<R>(f: impl FnOnce() -> R) -> (R, usize, usize) {
    let before = totals();
    let was = set_counting(true);
    let r = f();
    set_counting(was);
    let after = totals();
    (r, after.0 - before.0, after.1 - before.1)
}
