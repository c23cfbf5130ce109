//! Per-thread buffer pools for the per-object path (issue 18: no allocation per object).
//!
//! * [`lend`] (and [`zeroed`], [`lend_parts`] for `f64`) lends a zero-filled buffer of the
//!   asked length for the length of a closure; its contents are exactly those of
//!   `vec![0.0; len]`, so code moved from a fresh vector to a lent one computes the same bits.
//!   Calls may nest (each level takes its own buffer).
//! * [`take`] hands out an empty vector with capacity from the pool, and [`recycle`] gives a
//!   vector back: the images, observations, fit results and lists that the path hands from one
//!   stage to the next come from the pool and go back when the object is done.
//!
//! The buffers keep their capacity, so once a thread has measured an object of each size it
//! draws nothing is allocated again. A pool keeps at most [`POOL_MAX`] buffers and
//! [`POOL_BYTES`] of capacity per element type and thread.

use num_complex::Complex64 as C64;
use std::cell::RefCell;

/// A type with a per-thread pool of buffers.
pub(crate) trait Pooled: Copy + 'static {
    /// Runs `f` on this thread's pool of `Self` buffers.
    fn pool<R>(f: impl FnOnce(&mut Vec<Vec<Self>>) -> R) -> R;
}

macro_rules! pooled {
    ($($t:ty => $pool:ident),*) => {$(
        thread_local! {
            static $pool: RefCell<Vec<Vec<$t>>> = const { RefCell::new(Vec::new()) };
        }
        impl Pooled for $t {
            fn pool<R>(f: impl FnOnce(&mut Vec<Vec<Self>>) -> R) -> R {
                $pool.with_borrow_mut(f)
            }
        }
    )*};
}

pooled!(
    f64 => POOL_F64,
    C64 => POOL_C64,
    crate::fit::gmix::Gauss2D => POOL_GAUSS,
    crate::fit::model::Comp => POOL_COMP
);

/// Buffers kept per type and thread; beyond that a returned buffer is dropped (the pool holds
/// what the deepest use needs at once: a few dozen on the per-object path).
const POOL_MAX: usize = 64;

/// Bytes of capacity kept per type and thread: the bound on what a thread's pools hold
/// (a 256-pixel object's images are 0.5 MiB each: not all of them stay).
const POOL_BYTES: usize = 32 << 20;

/// An empty vector with capacity for `len` values: the pool's smallest buffer that holds
/// `len` when it is not much larger (at most `4·len + 1024`; a small image must not keep a
/// grid-sized buffer alive), else, when no buffer holds `len`, the largest one (which then
/// grows once), else a new vector.
pub(crate) fn take<T: Pooled>(len: usize) -> Vec<T> {
    let mut v = T::pool(|p| {
        let fits = (0..p.len())
            .filter(|&i| p[i].capacity() >= len)
            .min_by_key(|&i| p[i].capacity());
        let pick = match fits {
            Some(i) => (p[i].capacity() <= 4 * len + 1024).then_some(i),
            None => (0..p.len()).max_by_key(|&i| p[i].capacity()),
        };
        pick.map(|i| p.swap_remove(i))
    })
    .unwrap_or_default();
    v.clear();
    v
}

/// Gives `v` back to the pool (its contents are dropped, its capacity kept).
pub(crate) fn recycle<T: Pooled>(mut v: Vec<T>) {
    if v.capacity() == 0 {
        return;
    }
    v.clear();
    let size = |v: &Vec<T>| v.capacity() * std::mem::size_of::<T>();
    T::pool(|p| {
        if p.len() < POOL_MAX && p.iter().map(size).sum::<usize>() + size(&v) <= POOL_BYTES {
            p.push(v);
        }
    });
}

/// A copy of `v` in a vector from the pool.
pub(crate) fn copy_of<T: Pooled>(v: &[T]) -> Vec<T> {
    let mut o = take(v.len());
    o.extend_from_slice(v);
    o
}

/// The `len` values of `values` in a vector from the pool.
pub(crate) fn collect<T: Pooled>(len: usize, values: impl IntoIterator<Item = T>) -> Vec<T> {
    let mut o = take(len);
    o.extend(values);
    o
}

/// [`take`] filled with `len` copies of `fill`.
pub(crate) fn take_filled<T: Pooled>(len: usize, fill: T) -> Vec<T> {
    let mut v = take(len);
    v.resize(len, fill);
    v
}

/// Runs `f` with a buffer of `len` zeros (`T::default()`) lent from this thread's pool.
///
/// The buffer goes back to the pool when `f` returns (a panic in `f` drops it instead, which
/// only costs one allocation later).
pub(crate) fn lend<T: Pooled + Default, R>(len: usize, f: impl FnOnce(&mut [T]) -> R) -> R {
    let mut buf = take_filled(len, T::default());
    let out = f(&mut buf);
    recycle(buf);
    out
}

/// [`lend`] for `f64`: a zero-filled buffer of `len` values.
pub(crate) fn zeroed<R>(len: usize, f: impl FnOnce(&mut [f64]) -> R) -> R {
    lend(len, f)
}

/// [`lend`] cut into consecutive zero-filled slices of the lengths `lens`.
pub(crate) fn lend_parts<T: Pooled + Default, const N: usize, R>(
    lens: [usize; N],
    f: impl FnOnce([&mut [T]; N]) -> R,
) -> R {
    lend(lens.iter().sum(), |mut rest: &mut [T]| {
        let parts = lens.map(|n| {
            let (head, tail) = std::mem::take(&mut rest).split_at_mut(n);
            rest = tail;
            head
        });
        f(parts)
    })
}

/// [`lend_parts`] for `f64`.
pub(crate) fn zeroed_parts<const N: usize, R>(
    lens: [usize; N],
    f: impl FnOnce([&mut [f64]; N]) -> R,
) -> R {
    lend_parts(lens, f)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lent_buffers_are_zeroed_sized_and_reused() {
        // a used buffer comes back zero-filled at the new length
        zeroed(8, |b| b.fill(7.0));
        zeroed(5, |b| assert_eq!(b, &[0.0; 5]));
        // nesting takes distinct buffers
        zeroed(3, |a| {
            a[0] = 1.0;
            zeroed(3, |b| {
                assert_eq!(b, &[0.0; 3]);
                b[0] = 2.0;
            });
            assert_eq!(a[0], 1.0);
        });
        // parts are disjoint, in order, of the asked lengths
        zeroed_parts([2, 0, 3], |[a, b, c]| {
            assert_eq!((a.len(), b.len(), c.len()), (2, 0, 3));
            a.fill(1.0);
            c.fill(3.0);
        });
        zeroed(5, |b| assert_eq!(b, &[0.0; 5]));
        // the pool holds at most as many buffers as the deepest nesting used (two here)
        assert_eq!(f64::pool(|p| p.len()), 2);
        // each type has its own pool
        lend(2, |c: &mut [C64]| assert_eq!(c, &[C64::default(); 2]));
        assert_eq!((f64::pool(|p| p.len()), C64::pool(|p| p.len())), (2, 1));
    }

    /// `take` serves a request from the smallest buffer that holds it unless that is much
    /// larger, grows the largest when none holds it, and `recycle` keeps at most `POOL_MAX`
    /// buffers and `POOL_BYTES` per type (on a thread of its own: a fresh pool).
    #[test]
    fn take_picks_a_close_fit_and_the_pool_stays_bounded() {
        std::thread::spawn(|| {
            let caps = || {
                let mut c = f64::pool(|p| p.iter().map(Vec::capacity).collect::<Vec<_>>());
                c.sort();
                c
            };
            recycle(Vec::<f64>::with_capacity(100));
            recycle(Vec::<f64>::with_capacity(100_000));
            // a close fit: the 100-buffer serves 60 values
            let v: Vec<f64> = take(60);
            assert_eq!(v.capacity(), 100);
            recycle(v);
            // too large a fit (100 000 > 4·2000 + 1024): a new vector, the pool is untouched
            let v: Vec<f64> = take(2000);
            assert!(v.capacity() < 100_000);
            assert_eq!(caps(), [100, 100_000]);
            drop(v);
            // nothing holds 200 000: the largest buffer is taken (and grows when filled)
            let v: Vec<f64> = take_filled(200_000, 1.0);
            assert!(v.capacity() >= 200_000 && v.iter().all(|&x| x == 1.0));
            assert_eq!(caps(), [100]);
            recycle(v);
            // at most POOL_MAX buffers
            for _ in 0..POOL_MAX + 10 {
                recycle(Vec::<f64>::with_capacity(8));
            }
            assert_eq!(f64::pool(|p| p.len()), POOL_MAX);
            // at most POOL_BYTES of capacity: a buffer that would pass it is dropped
            f64::pool(Vec::clear);
            recycle(Vec::<f64>::with_capacity(POOL_BYTES / 8));
            recycle(Vec::<f64>::with_capacity(1));
            assert_eq!(caps(), [POOL_BYTES / 8]);
        })
        .join()
        .unwrap();
    }
}
