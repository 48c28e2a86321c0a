//! Single-threaded `f32` matrix products on the `gemm` crate (the crate burn's flex backend
//! multiplies with), written straight into a caller's buffer.
//!
//! The CPU training kernels (`flex_conv`) run one product per image on rayon's pool, so a product
//! here never spreads over threads itself, and its result needs no tensor of its own: flex's
//! `matmul` allocates every result as a zero-filled byte vector and then copies it to realign it
//! (docs/TRAINING-SPEED.md). Operands are views with any row and column stride, so a transposed
//! operand costs nothing.

use std::mem::MaybeUninit;

/// A read-only `rows x cols` view of `data`: element `(i, j)` at `i * row_stride + j *
/// col_stride`.
#[derive(Clone, Copy, Debug)]
pub struct MatRef<'a> {
    data: &'a [f32],
    rows: usize,
    cols: usize,
    row_stride: usize,
    col_stride: usize,
}

impl<'a> MatRef<'a> {
    /// `data` read as a row-major `rows x cols` matrix.
    ///
    /// # Panics
    /// If `data` holds fewer than `rows * cols` values.
    pub fn row_major(data: &'a [f32], rows: usize, cols: usize) -> Self {
        assert!(
            data.len() >= rows * cols,
            "a {rows}x{cols} matrix needs {} values, the slice has {}",
            rows * cols,
            data.len()
        );
        MatRef {
            data,
            rows,
            cols,
            row_stride: cols,
            col_stride: 1,
        }
    }

    /// The transpose (the same values, strides swapped).
    pub fn t(self) -> Self {
        MatRef {
            data: self.data,
            rows: self.cols,
            cols: self.rows,
            row_stride: self.col_stride,
            col_stride: self.row_stride,
        }
    }

    pub fn rows(&self) -> usize {
        self.rows
    }

    pub fn cols(&self) -> usize {
        self.cols
    }
}

/// How a product meets what the destination holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Write {
    /// `dst = lhs * rhs`; the destination's old values are never read.
    Overwrite,
    /// `dst += lhs * rhs`.
    Accumulate,
}

/// `dst (row-major, lhs.rows() x rhs.cols()) = or += lhs * rhs`.
///
/// # Panics
/// If the shapes do not chain or `dst` is not exactly `lhs.rows() * rhs.cols()` long.
pub fn matmul(dst: &mut [f32], lhs: MatRef, rhs: MatRef, write: Write) {
    // SAFETY: an initialised f32 is a valid MaybeUninit<f32>, and `product` writes only f32 values.
    let dst = unsafe { &mut *(dst as *mut [f32] as *mut [MaybeUninit<f32>]) };
    product(dst, lhs, rhs, write);
}

/// `dst = lhs * rhs` into memory that may be uninitialised: every element of `dst` is written,
/// so after the call it holds `lhs.rows() * rhs.cols()` initialised values.
///
/// # Panics
/// As [`matmul`].
pub fn matmul_uninit(dst: &mut [MaybeUninit<f32>], lhs: MatRef, rhs: MatRef) {
    product(dst, lhs, rhs, Write::Overwrite);
}

fn product(dst: &mut [MaybeUninit<f32>], lhs: MatRef, rhs: MatRef, write: Write) {
    let (m, k, n) = (lhs.rows, lhs.cols, rhs.cols);
    assert_eq!(
        rhs.rows, k,
        "a {m}x{k} matrix times a {}x{n} one: inner sizes differ",
        rhs.rows
    );
    assert_eq!(
        dst.len(),
        m * n,
        "the destination of a {m}x{n} product holds {} values",
        dst.len()
    );
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if write == Write::Overwrite {
            dst.fill(MaybeUninit::new(0.0));
        }
        return;
    }
    for v in [&lhs, &rhs] {
        let last = (v.rows - 1) * v.row_stride + (v.cols - 1) * v.col_stride;
        assert!(last < v.data.len(), "a matrix view reaches past its slice");
    }
    // SAFETY: the asserts above keep every element gemm reads (lhs and rhs, `rows x cols` at their
    // strides) inside its slice and every element it writes (`m x n` row-major) inside `dst`,
    // which is borrowed mutably, so it aliases neither operand. With `read_dst` false gemm
    // writes each destination element once without reading it, so `dst` may be uninitialised.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr().cast::<f32>(),
            1,
            n as isize,
            write == Write::Accumulate,
            lhs.data.as_ptr(),
            lhs.col_stride as isize,
            lhs.row_stride as isize,
            rhs.data.as_ptr(),
            rhs.col_stride as isize,
            rhs.row_stride as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

/// A vector of `len` values whose chunks of `chunk` values are filled, in parallel, by `fill`
/// (called with the chunk's index), which must write every value of its chunk through
/// [`matmul_uninit`] or [`MaybeUninit::write`].
pub(crate) fn filled_in_parallel(
    len: usize,
    chunk: usize,
    fill: impl Fn(usize, &mut [MaybeUninit<f32>]) + Sync + Send,
) -> Vec<f32> {
    use rayon::prelude::*;
    assert!(
        chunk > 0 && len % chunk == 0,
        "{len} values in chunks of {chunk}"
    );
    let mut v: Vec<f32> = Vec::with_capacity(len);
    v.spare_capacity_mut()[..len]
        .par_chunks_mut(chunk)
        .enumerate()
        .for_each(|(i, c)| fill(i, c));
    // SAFETY: `fill`'s contract is to initialise every value of each chunk, and the chunks cover
    // the first `len` values of the spare capacity.
    unsafe { v.set_len(len) };
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(a: &[f32], b: &[f32], m: usize, k: usize, n: usize) -> Vec<f32> {
        let mut c = vec![0.0f32; m * n];
        for i in 0..m {
            for j in 0..n {
                c[i * n + j] = (0..k).map(|p| a[i * k + p] * b[p * n + j]).sum();
            }
        }
        c
    }

    fn values(len: usize, seed: usize) -> Vec<f32> {
        (0..len)
            .map(|i| (((i * 7919 + seed * 104_729) % 1000) as f32) / 250.0 - 2.0)
            .collect()
    }

    fn transpose(a: &[f32], rows: usize, cols: usize) -> Vec<f32> {
        let mut t = vec![0.0; a.len()];
        for i in 0..rows {
            for j in 0..cols {
                t[j * rows + i] = a[i * cols + j];
            }
        }
        t
    }

    fn close(got: &[f32], want: &[f32]) {
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            assert!((g - w).abs() <= 1e-4 * (1.0 + w.abs()), "{i}: {g} vs {w}");
        }
    }

    /// Plain, transposed and accumulating products equal a triple loop, at sizes that span
    /// gemm's blocking (odd sizes, a long inner axis).
    #[test]
    fn products_equal_a_triple_loop() {
        for (m, k, n) in [(1, 1, 1), (5, 7, 3), (17, 300, 33), (64, 27, 400)] {
            let (a, b) = (values(m * k, 1), values(k * n, 2));
            let want = naive(&a, &b, m, k, n);
            let mut c = vec![f32::NAN; m * n];
            matmul(
                &mut c,
                MatRef::row_major(&a, m, k),
                MatRef::row_major(&b, k, n),
                Write::Overwrite,
            );
            close(&c, &want);
            // the same product from transposed storage of both operands
            let (at, bt) = (transpose(&a, m, k), transpose(&b, k, n));
            let mut c2 = vec![0.0; m * n];
            matmul(
                &mut c2,
                MatRef::row_major(&at, k, m).t(),
                MatRef::row_major(&bt, n, k).t(),
                Write::Overwrite,
            );
            close(&c2, &want);
            // accumulating onto the first result doubles it
            matmul(
                &mut c,
                MatRef::row_major(&a, m, k),
                MatRef::row_major(&b, k, n),
                Write::Accumulate,
            );
            let twice: Vec<f32> = want.iter().map(|v| 2.0 * v).collect();
            close(&c, &twice);
        }
    }

    #[test]
    fn an_empty_inner_axis_gives_zeros() {
        let mut c = vec![f32::NAN; 6];
        matmul(
            &mut c,
            MatRef::row_major(&[], 2, 0),
            MatRef::row_major(&[], 0, 3),
            Write::Overwrite,
        );
        assert_eq!(c, vec![0.0; 6]);
    }

    #[test]
    #[should_panic(expected = "inner sizes differ")]
    fn mismatched_shapes_panic() {
        let a = [0.0; 6];
        let mut c = [0.0; 4];
        matmul(
            &mut c,
            MatRef::row_major(&a, 2, 3),
            MatRef::row_major(&a, 2, 3),
            Write::Overwrite,
        );
    }

    #[test]
    fn parallel_fill_covers_every_chunk() {
        let v = filled_in_parallel(12, 3, |i, c| {
            for (j, x) in c.iter_mut().enumerate() {
                x.write((i * 10 + j) as f32);
            }
        });
        assert_eq!(
            v,
            vec![0., 1., 2., 10., 11., 12., 20., 21., 22., 30., 31., 32.]
        );
    }
}
