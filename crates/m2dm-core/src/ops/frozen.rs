//! The weights declared constant on this thread ([`super::frozen_weights`]), and their packed forms.
//!
//! A weight is known by its buffer: the address of its first element, its shape and its strides. The cache keeps a
//! handle to the buffer, so it is not freed and its address not reused while the entry lives; a layer whose weight
//! is written to in that time gets a copy of its own (ndarray's arrays are copied on write when shared), at another
//! address, which is packed afresh.
//!
//! A scope's packings go to the thread's own cache, emptied when the outermost scope closes, or to a [`Store`]
//! that the scope was opened with ([`super::PackedWeights`]), which outlives it: the innermost scope with a store
//! decides.

use std::cell::RefCell;
use std::collections::HashMap;
use std::sync::{Arc, Mutex, PoisonError};

use ndarray::Ix2;

use super::cpu::Array;
use super::gemm::PackedWeight;

type Key = (usize, Vec<usize>, Vec<isize>);

/// Packed weights, with the arrays they were packed from.
pub(super) type Cache = HashMap<Key, (Array, Arc<PackedWeight>)>;

/// A cache shared between threads and kept between scopes.
pub(super) type Store = Arc<Mutex<Cache>>;

#[derive(Default)]
struct Scope {
    /// For each open scope on this thread, outermost first, the store it was opened with.
    open: Vec<Option<Store>>,
    /// The packings of scopes without a store.
    packed: Cache,
}

thread_local! {
    static SCOPE: RefCell<Scope> = RefCell::default();
}

/// Opens a scope on this thread (scopes nest), its packings kept in `store` if it has one.
pub(super) fn enter(store: Option<Store>) {
    SCOPE.with_borrow_mut(|s| s.open.push(store));
}

/// Closes the innermost scope; the thread's own packings go with the outermost.
pub(super) fn leave() {
    SCOPE.with_borrow_mut(|s| {
        s.open.pop();
        if s.open.is_empty() {
            s.packed.clear();
        }
    });
}

/// Whether a scope is open on this thread.
pub(super) fn active() -> bool {
    SCOPE.with_borrow(|s| !s.open.is_empty())
}

/// The packed form of the two-dimensional `weight`, packed on first use in the open scope (or its store).
pub(super) fn packed(weight: &Array) -> Arc<PackedWeight> {
    let key = (weight.as_ptr() as usize, weight.shape().to_vec(), weight.strides().to_vec());
    let store = SCOPE.with_borrow(|s| s.open.iter().rev().find_map(Clone::clone));
    if let Some(found) = with_cache(store.as_ref(), |cache| cache.get(&key).map(|(_, p)| Arc::clone(p))) {
        return found;
    }
    let view = weight.view().into_dimensionality::<Ix2>().expect("a weight has two dimensions");
    let packed = Arc::new(PackedWeight::new(&view));
    let entry = (weight.clone(), Arc::clone(&packed));
    with_cache(store.as_ref(), |cache| cache.insert(key, entry));
    packed
}

/// `f` of the cache the open scope packs into: `store`, or this thread's own.
fn with_cache<R>(store: Option<&Store>, f: impl FnOnce(&mut Cache) -> R) -> R {
    match store {
        Some(store) => f(&mut lock(store)),
        None => SCOPE.with_borrow_mut(|s| f(&mut s.packed)),
    }
}

/// The store's cache; a thread that panicked while holding it left it whole (entries are inserted whole).
pub(super) fn lock(store: &Store) -> std::sync::MutexGuard<'_, Cache> {
    store.lock().unwrap_or_else(PoisonError::into_inner)
}

/// How many weights are packed in this thread's own cache.
#[cfg(test)]
pub(super) fn len() -> usize {
    SCOPE.with_borrow(|s| s.packed.len())
}
