//! A global allocator that counts the allocations and frees of the threads that asked
//! ([`count_this_thread`]) while armed ([`arm`]): what the allocation tests of the loop
//! (`loop_alloc.rs`) and of the arms' step (`skillspring-mujoco`'s `step_alloc.rs`) count.
//! A test installs it with `#[global_allocator] static GLOBAL: Counting = Counting;`.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

pub struct Counting;

static ARMED: AtomicBool = AtomicBool::new(false);
static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);
static FREES: AtomicU64 = AtomicU64::new(0);
thread_local! {
    static COUNTED_THREAD: Cell<bool> = const { Cell::new(false) };
}

/// Counts this thread's allocations from now on, while armed.
pub fn count_this_thread() {
    COUNTED_THREAD.with(|f| f.set(true));
}

/// Starts (`true`) or stops counting.
pub fn arm(armed: bool) {
    ARMED.store(armed, Ordering::Relaxed);
}

/// Allocations (reallocations included) and frees counted so far.
pub fn counts() -> (u64, u64) {
    (
        ALLOCATIONS.load(Ordering::Relaxed),
        FREES.load(Ordering::Relaxed),
    )
}

fn counted() -> bool {
    // try_with: a thread's last frees run while its thread-locals are torn down.
    ARMED.load(Ordering::Relaxed) && COUNTED_THREAD.try_with(Cell::get).unwrap_or(false)
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if counted() {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        if counted() {
            FREES.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, size: usize) -> *mut u8 {
        if counted() {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.realloc(ptr, layout, size) }
    }
}
