//! The weights declared constant on this thread ([`super::frozen_weights`]), and their packed forms.
//!
//! A weight is known by its buffer: the address of its first element, its shape and its strides. The cache keeps a
//! handle to the buffer, so it is not freed and its address not reused while the entry lives; a layer whose weight
//! is written to in that time gets a copy of its own (ndarray's arrays are copied on write when shared), at another
//! address, which is packed afresh.

use std::cell::RefCell;
use std::collections::HashMap;
use std::rc::Rc;

use ndarray::Ix2;

use super::cpu::Array;
use super::gemm::PackedWeight;

type Key = (usize, Vec<usize>, Vec<isize>);

#[derive(Default)]
struct Scope {
    /// Guards alive on this thread.
    depth: usize,
    /// The packed weights, with the arrays they were packed from.
    packed: HashMap<Key, (Array, Rc<PackedWeight>)>,
}

thread_local! {
    static SCOPE: RefCell<Scope> = RefCell::default();
}

/// Opens a scope on this thread (scopes nest).
pub(super) fn enter() {
    SCOPE.with_borrow_mut(|s| s.depth += 1);
}

/// Closes a scope; the packed weights go with the outermost.
pub(super) fn leave() {
    SCOPE.with_borrow_mut(|s| {
        s.depth -= 1;
        if s.depth == 0 {
            s.packed.clear();
        }
    });
}

/// Whether a scope is open on this thread.
pub(super) fn active() -> bool {
    SCOPE.with_borrow(|s| s.depth > 0)
}

/// The packed form of the two-dimensional `weight`, packed on first use in the open scope.
pub(super) fn packed(weight: &Array) -> Rc<PackedWeight> {
    let key = (weight.as_ptr() as usize, weight.shape().to_vec(), weight.strides().to_vec());
    if let Some(found) = SCOPE.with_borrow(|s| s.packed.get(&key).map(|(_, p)| Rc::clone(p))) {
        return found;
    }
    let view = weight.view().into_dimensionality::<Ix2>().expect("a weight has two dimensions");
    let packed = Rc::new(PackedWeight::new(&view));
    SCOPE.with_borrow_mut(|s| s.packed.insert(key, (weight.clone(), Rc::clone(&packed))));
    packed
}

/// How many weights are packed in the open scope.
#[cfg(test)]
pub(super) fn len() -> usize {
    SCOPE.with_borrow(|s| s.packed.len())
}
