//! The iceoryx2 service type every haptop process uses: [`RtIpc`].
//!
//! It is iceoryx2's own `ipc::Service` in every building block — the same
//! shared-memory layout, connections, events, monitoring and naming, so a
//! plain `ipc::Service` process interoperates with it — except one: the
//! thread-safety policy of the process-local reference-counted state that
//! iceoryx2 0.10 creates for **every loaned sample**
//! (`SampleMutUninit::new → ChunkMutSharedState::new → ArcSyncPolicy::new`).
//! `ipc::Service` uses `SingleThreaded`, an `Rc::new` — one 48-byte heap
//! allocation per published sample, on the real-time path of every
//! publishing loop. [`PooledRc`] serves that state from a fixed pool of
//! preallocated blocks instead: a lock-free (tagged Treiber stack) free list
//! in static memory, no heap, no lock, no system call.
//!
//! - Objects that do not fit a block (the large port states created when a
//!   port is built, at start-up) go to the heap as before; so does any object
//!   when the pool is exhausted, which is counted ([`pool_fallbacks`]) and
//!   never fails.
//! - Like `SingleThreaded`, a [`PooledRc`] is neither `Send` nor `Sync`, so
//!   ports stay on the thread that made them (the reference count is not
//!   atomic; the free list is, because two threads may own ports each).
//! - Proved by `tests/alloc_free.rs`: a loop publishing and polling every
//!   cycle makes zero heap allocations in 10 000 cycles.

use core::cell::{Cell, UnsafeCell};
use core::fmt::{self, Debug};
use core::marker::PhantomData;
use core::mem::{align_of, size_of, MaybeUninit};
use core::ops::Deref;
use core::ptr::NonNull;
use core::sync::atomic::{AtomicU32, AtomicU64, Ordering};
use iceoryx2_bb_elementary_traits::testing::abandonable::Abandonable;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;
use iceoryx2_cal::arc_sync_policy::{ArcSyncPolicy, ArcSyncPolicyCreationError, LockGuard};
use iceoryx2_cal::shm_allocator::bump_allocator::BumpAllocator;
use iceoryx2_cal::shm_allocator::pool_allocator::PoolAllocator;
use iceoryx2_cal::*;

/// haptop's iceoryx2 service type: `ipc::Service` with a pooled,
/// allocation-free per-sample state ([`PooledRc`]).
#[derive(Debug, Clone)]
pub struct RtIpc {}

impl iceoryx2::service::Service for RtIpc {
    type StaticStorage = static_storage::recommended::Ipc;
    type ConfigSerializer = serialize::recommended::Recommended;
    type PersistentDynamicStorage<T: Debug + Send + Sync + ZeroCopySend + 'static> =
        dynamic_storage::recommended::PersistentIpc<T>;
    type Bag = bag::recommended::Recommended;
    type DynamicStorage<T: Debug + Send + Sync + ZeroCopySend + 'static> =
        dynamic_storage::recommended::Ipc<T>;
    type ServiceNameHasher = hash::recommended::Recommended;
    type SharedMemory = shared_memory::recommended::Ipc<PoolAllocator>;
    type ResizableSharedMemory = resizable_shared_memory::recommended::Ipc<PoolAllocator>;
    type Connection = zero_copy_connection::recommended::Ipc;
    type Event = event::recommended::Ipc;
    type Monitoring = monitoring::recommended::Ipc;
    type Reactor = reactor::recommended::Ipc;
    type ArcThreadSafetyPolicy<T: Send + Debug + Abandonable> = PooledRc<T>;
    type BlackboardMgmt<KeyType: Send + Sync + Debug + ZeroCopySend + 'static> =
        dynamic_storage::recommended::Ipc<KeyType>;
    type BlackboardPayload = shared_memory::recommended::Ipc<BumpAllocator>;
    type UniqueId = iceoryx2::unique_id_generator::unique_system_id::UniqueSystemId;
}

impl iceoryx2::service::internal::ServiceInternal<RtIpc> for RtIpc {}

/// Bytes of one pool block: the per-sample state (a pointer and three
/// atomics, plus our count) is 40 bytes; room to spare for 0.10.x changes.
pub const POOL_BLOCK_BYTES: usize = 128;
/// Blocks in the pool. Live objects are the samples a process holds loaned
/// at once (a few per publisher), so this is ample.
pub const POOL_BLOCKS: usize = 1024;

#[repr(C, align(64))]
struct Block([u8; POOL_BLOCK_BYTES]);

struct Pool {
    blocks: [UnsafeCell<MaybeUninit<Block>>; POOL_BLOCKS],
    /// Next index of each free block (index + 1; 0 = end of list).
    next: [AtomicU32; POOL_BLOCKS],
    /// Free-list head: (ABA tag << 32) | (index + 1); 0 in the low half = empty.
    head: AtomicU64,
    /// Blocks never handed out yet are taken from here first.
    bump: AtomicU32,
    /// Objects that went to the heap because the pool was exhausted.
    fallbacks: AtomicU64,
    in_use: AtomicU32,
}

// SAFETY: a block is owned by exactly one PooledRc between `take` and
// `give`; the free list itself is atomics only.
unsafe impl Sync for Pool {}

static POOL: Pool = Pool {
    blocks: [const { UnsafeCell::new(MaybeUninit::uninit()) }; POOL_BLOCKS],
    next: [const { AtomicU32::new(0) }; POOL_BLOCKS],
    head: AtomicU64::new(0),
    bump: AtomicU32::new(0),
    fallbacks: AtomicU64::new(0),
    in_use: AtomicU32::new(0),
};

impl Pool {
    fn take(&self) -> Option<usize> {
        let mut head = self.head.load(Ordering::Acquire);
        loop {
            let idx1 = (head & 0xFFFF_FFFF) as u32;
            if idx1 == 0 {
                break;
            }
            let idx = (idx1 - 1) as usize;
            let next = self.next[idx].load(Ordering::Relaxed);
            let tag = (head >> 32).wrapping_add(1);
            let new = (tag << 32) | u64::from(next);
            match self
                .head
                .compare_exchange_weak(head, new, Ordering::AcqRel, Ordering::Acquire)
            {
                Ok(_) => {
                    self.in_use.fetch_add(1, Ordering::Relaxed);
                    return Some(idx);
                }
                Err(h) => head = h,
            }
        }
        let b = self.bump.fetch_add(1, Ordering::Relaxed) as usize;
        if b < POOL_BLOCKS {
            self.in_use.fetch_add(1, Ordering::Relaxed);
            Some(b)
        } else {
            self.bump.store(POOL_BLOCKS as u32, Ordering::Relaxed);
            None
        }
    }

    fn give(&self, idx: usize) {
        let mut head = self.head.load(Ordering::Acquire);
        loop {
            self.next[idx].store((head & 0xFFFF_FFFF) as u32, Ordering::Relaxed);
            let tag = (head >> 32).wrapping_add(1);
            let new = (tag << 32) | (idx as u64 + 1);
            match self
                .head
                .compare_exchange_weak(head, new, Ordering::AcqRel, Ordering::Acquire)
            {
                Ok(_) => {
                    self.in_use.fetch_sub(1, Ordering::Relaxed);
                    return;
                }
                Err(h) => head = h,
            }
        }
    }

    fn ptr(&self, idx: usize) -> *mut u8 {
        self.blocks[idx].get().cast()
    }

    fn index_of(&self, p: *const u8) -> Option<usize> {
        let base = self.blocks.as_ptr() as usize;
        let a = p as usize;
        let end = base + POOL_BLOCKS * size_of::<UnsafeCell<MaybeUninit<Block>>>();
        (a >= base && a < end).then(|| (a - base) / size_of::<UnsafeCell<MaybeUninit<Block>>>())
    }
}

/// Objects that went to the heap because the pool was exhausted (should stay 0).
pub fn pool_fallbacks() -> u64 {
    POOL.fallbacks.load(Ordering::Relaxed)
}

/// Pool blocks currently in use.
pub fn pool_in_use() -> u32 {
    POOL.in_use.load(Ordering::Relaxed)
}

struct Inner<T> {
    count: Cell<usize>,
    value: T,
}

const fn fits<T>() -> bool {
    size_of::<Inner<T>>() <= POOL_BLOCK_BYTES && align_of::<Inner<T>>() <= align_of::<Block>()
}

/// A single-threaded reference-counted pointer (like `Rc`) whose storage
/// comes from the static pool when `T` fits a block, else from the heap.
/// iceoryx2's `ArcSyncPolicy` for [`RtIpc`].
pub struct PooledRc<T> {
    ptr: NonNull<Inner<T>>,
    /// Neither Send nor Sync, like `Rc`.
    _not_send: PhantomData<*const Inner<T>>,
}

impl<T> PooledRc<T> {
    fn new_inner(value: T) -> Self {
        let inner = Inner {
            count: Cell::new(1),
            value,
        };
        if fits::<T>() {
            if let Some(idx) = POOL.take() {
                let p = POOL.ptr(idx).cast::<Inner<T>>();
                // SAFETY: the block is ours, large and aligned enough (fits).
                unsafe { p.write(inner) };
                return Self {
                    ptr: unsafe { NonNull::new_unchecked(p) },
                    _not_send: PhantomData,
                };
            }
            POOL.fallbacks.fetch_add(1, Ordering::Relaxed);
        }
        Self {
            ptr: NonNull::from(Box::leak(Box::new(inner))),
            _not_send: PhantomData,
        }
    }

    fn inner(&self) -> &Inner<T> {
        // SAFETY: valid while any PooledRc to it exists.
        unsafe { self.ptr.as_ref() }
    }

    /// Frees the storage of a value that was dropped or abandoned.
    ///
    /// # Safety
    /// The last reference; `value` already dropped or abandoned.
    unsafe fn release_storage(ptr: NonNull<Inner<T>>) {
        match POOL.index_of(ptr.as_ptr().cast()) {
            Some(idx) => POOL.give(idx),
            None => {
                let b = unsafe { Box::from_raw(ptr.as_ptr().cast::<MaybeUninit<Inner<T>>>()) };
                drop(b);
            }
        }
    }
}

impl<T> Clone for PooledRc<T> {
    fn clone(&self) -> Self {
        let c = &self.inner().count;
        c.set(c.get() + 1);
        Self {
            ptr: self.ptr,
            _not_send: PhantomData,
        }
    }
}

impl<T> Drop for PooledRc<T> {
    fn drop(&mut self) {
        let c = &self.inner().count;
        let n = c.get() - 1;
        c.set(n);
        if n == 0 {
            // SAFETY: last reference: drop the value, then free its block.
            unsafe {
                core::ptr::drop_in_place(core::ptr::addr_of_mut!((*self.ptr.as_ptr()).value));
                Self::release_storage(self.ptr);
            }
        }
    }
}

impl<T: Debug> Debug for PooledRc<T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("PooledRc")
            .field("value", &self.inner().value)
            .finish()
    }
}

impl<T: Send + Abandonable> Abandonable for PooledRc<T> {
    unsafe fn abandon_in_place(this: NonNull<Self>) {
        // As iceoryx2's SingleThreaded: the unique owner abandons the value
        // (its storage is leaked on purpose: nothing of it runs again);
        // a shared one just gives up its reference.
        let this = unsafe { &mut *this.as_ptr() };
        let c = &this.inner().count;
        if c.get() == 1 {
            unsafe {
                T::abandon_in_place(NonNull::new_unchecked(core::ptr::addr_of_mut!(
                    (*this.ptr.as_ptr()).value
                )))
            };
        } else {
            c.set(c.get() - 1);
        }
    }
}

/// The "lock" of a single-threaded policy: plain shared access.
pub struct Guard<'parent, T> {
    data: &'parent T,
}

impl<T> Deref for Guard<'_, T> {
    type Target = T;
    fn deref(&self) -> &T {
        self.data
    }
}

impl<'parent, T: Send + Abandonable> LockGuard<'parent, T> for Guard<'parent, T> {}

impl<T: Send + Debug + Abandonable> ArcSyncPolicy<T> for PooledRc<T> {
    type LockGuard<'parent>
        = Guard<'parent, T>
    where
        Self: 'parent,
        T: 'parent;

    fn new(value: T) -> Result<Self, ArcSyncPolicyCreationError> {
        Ok(Self::new_inner(value))
    }

    fn lock(&self) -> Self::LockGuard<'_> {
        Guard {
            data: &self.inner().value,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::rc::Rc;

    #[derive(Debug)]
    struct Tracked(Rc<Cell<u32>>, #[allow(dead_code)] [u64; 3]);
    impl Drop for Tracked {
        fn drop(&mut self) {
            self.0.set(self.0.get() + 1);
        }
    }

    // One test, in sequence: the pool is process-global, and exhausting it
    // must not race the other checks.
    #[test]
    fn pool_semantics() {
        small_values_live_in_the_pool_and_are_dropped_exactly_once();
        large_values_go_to_the_heap_and_still_drop();
        blocks_are_reused_and_exhaustion_falls_back_without_failing();
        free_list_survives_two_threads();
    }

    fn small_values_live_in_the_pool_and_are_dropped_exactly_once() {
        let drops = Rc::new(Cell::new(0));
        let before = pool_in_use();
        let a = PooledRc::new_inner(Tracked(drops.clone(), [1, 2, 3]));
        assert!(POOL.index_of(a.ptr.as_ptr().cast()).is_some());
        assert!(pool_in_use() > before);
        let b = a.clone();
        drop(a);
        assert_eq!(drops.get(), 0);
        assert_eq!(b.inner().value.1, [1, 2, 3]);
        drop(b);
        assert_eq!(drops.get(), 1);
    }

    fn large_values_go_to_the_heap_and_still_drop() {
        let v = PooledRc::new_inner([7u8; 4096]);
        assert!(POOL.index_of(v.ptr.as_ptr().cast()).is_none());
        let w = v.clone();
        drop(v);
        assert_eq!(w.inner().value[4095], 7);
    }

    fn blocks_are_reused_and_exhaustion_falls_back_without_failing() {
        let fb = pool_fallbacks();
        let all: Vec<_> = (0..POOL_BLOCKS + 3).map(PooledRc::new_inner).collect();
        assert!(pool_fallbacks() >= fb + 3);
        for (i, p) in all.iter().enumerate() {
            assert_eq!(p.inner().value, i);
        }
        drop(all);
        let x = PooledRc::new_inner(5usize);
        assert!(POOL.index_of(x.ptr.as_ptr().cast()).is_some());
    }

    fn free_list_survives_two_threads() {
        let h: Vec<_> = (0..2)
            .map(|t| {
                std::thread::spawn(move || {
                    for i in 0..20_000usize {
                        let a = PooledRc::new_inner(i + t);
                        let b = PooledRc::new_inner(i * 2);
                        assert_eq!(a.inner().value, i + t);
                        assert_eq!(b.inner().value, i * 2);
                    }
                })
            })
            .collect();
        for j in h {
            j.join().unwrap();
        }
    }
}
