//! A fully connected network with tanh hidden layers and a linear output, batch-major on faer.

use super::real::{Real, cast_slice, tanh_backward};
use crate::checkpoint::{CheckpointError, Persist, Tensors};
use faer::{Accum, Mat, MatMut, MatRef, Par};
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};

/// `dst (+)= alpha * lhs * rhs` on one thread, leaving the CPU's vector state clean.
///
/// faer's kernels use AVX/AVX-512 and may return with the upper vector lanes dirty; the scalar
/// code that follows (tanh from libm, the optimiser) is then compiled as legacy SSE, and every
/// mixed instruction pays a state-transition penalty. Measured here: a 128x64x64 product followed by
/// 8k `tanh` calls ran 11x faster with `vzeroupper` after the product.
fn seq_matmul<T: Real>(dst: MatMut<'_, T>, accum: Accum, lhs: MatRef<'_, T>, rhs: MatRef<'_, T>) {
    faer::linalg::matmul::matmul(dst, accum, lhs, rhs, T::from_f64(1.0), Par::Seq);
    clear_upper_vector_state();
}

#[inline]
fn clear_upper_vector_state() {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx") {
        // SAFETY: AVX is present (checked above); `vzeroupper` only zeroes the upper lanes of the
        // vector registers, which hold no live value between Rust statements.
        unsafe { std::arch::x86_64::_mm256_zeroupper() }
    }
}

/// A random `rows x cols` matrix with orthonormal columns (if `rows >= cols`) or orthonormal rows
/// (otherwise), times `gain`: `torch.nn.init.orthogonal_`.
///
/// It is the `Q` factor of the QR decomposition of a standard Gaussian `max x min` matrix, with each
/// column's sign flipped where `diag(R)` is negative so that the result is Haar-distributed.
pub fn orthogonal(rows: usize, cols: usize, gain: f64, rng: &mut dyn Rng) -> Mat<f64> {
    let (big, small) = (rows.max(cols), rows.min(cols));
    if small == 0 {
        return Mat::zeros(rows, cols);
    }
    let g = Mat::<f64>::from_fn(big, small, |_, _| StandardNormal.sample(rng));
    let qr = g.qr();
    let mut q = qr.compute_thin_Q();
    let r = qr.thin_R();
    for j in 0..small {
        let s = if r[(j, j)] < 0.0 { -gain } else { gain };
        for x in q.col_as_slice_mut(j) {
            *x *= s;
        }
    }
    if rows >= cols { q } else { q.transpose().to_owned() }
}

/// Where one layer's weight and bias sit in the flat parameter vector.
#[derive(Debug, Clone, Copy)]
struct Layer {
    fan_in: usize,
    fan_out: usize,
    /// Offset of the `fan_in x fan_out` column-major weight.
    w: usize,
    /// Offset of the `fan_out` bias.
    b: usize,
}

/// Activation buffers for one kind of pass, grown to the largest batch seen and then reused.
#[derive(Debug, Clone)]
struct Workspace<T: Real> {
    /// Rows every buffer has room for.
    cap: usize,
    /// `acts[0]` is the input, `acts[l + 1]` the output of layer `l` (after tanh for hidden ones).
    acts: Vec<Mat<T>>,
    /// `deltas[l]`: dL/d(pre-activation of layer `l`), only for the training workspace.
    deltas: Vec<Mat<T>>,
    /// One input row, contiguous, for the small-batch path of the forward pass.
    row: Vec<T>,
}

impl<T: Real> Default for Workspace<T> {
    fn default() -> Self {
        Workspace { cap: 0, acts: Vec::new(), deltas: Vec::new(), row: Vec::new() }
    }
}

/// Batches of at most this many rows go through dot products on the weights' contiguous columns
/// instead of faer's matmul, which packs the whole weight matrix on every call: for the one row of
/// a single actor's step that packing is most of the cost (`benches/components.rs`,
/// `infer_1_row/*`).
const SMALL_BATCH: usize = 4;

/// `sum_k a_k b_k` with eight independent partial sums (so that the compiler can keep several
/// vector lanes busy), added pairwise.
#[inline]
fn dot<T: Real>(a: &[T], b: &[T]) -> T {
    debug_assert_eq!(a.len(), b.len());
    let mut acc = [T::from_f64(0.0); 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..8 {
            acc[k] += x[k] * y[k];
        }
    }
    let mut t = ((acc[0] + acc[1]) + (acc[2] + acc[3])) + ((acc[4] + acc[5]) + (acc[6] + acc[7]));
    for (x, y) in ra.iter().zip(rb) {
        t += x * y;
    }
    t
}

impl<T: Real> Workspace<T> {
    fn ensure(&mut self, n: usize, sizes: &[usize], with_deltas: bool) {
        if n <= self.cap && !self.acts.is_empty() {
            return;
        }
        let cap = n.max(self.cap);
        self.acts = sizes.iter().map(|&w| Mat::zeros(cap, w)).collect();
        if with_deltas {
            self.deltas = sizes[1..].iter().map(|&w| Mat::zeros(cap, w)).collect();
        }
        self.cap = cap;
    }
}

/// A multi-layer perceptron: `tanh` hidden layers and a linear output layer.
///
/// `T` is the precision of the weights, activations and gradients: `f64` by default, or `f32`
/// ([`Mlp::cast`]), whose products run at about twice the rate and whose `tanh` is vectorised.
///
/// Batches are matrices with one sample per row (`n x input_dim` in, `n x output_dim` out) and a
/// layer computes `Y = X W + 1 b^T` with `W` stored `fan_in x fan_out`; all products run with
/// [`Par::Seq`]. Activation buffers grow to the largest batch seen and are reused afterwards.
///
/// # Parameters and gradients
///
/// All parameters live in one flat vector ([`Mlp::params`]): for each layer in order, its weight
/// `W` column-major (`W[i, j]` at `i + j * fan_in`), then its bias. [`Mlp::grads`] has the same
/// layout. [`Mlp::backward`] *adds* to the gradient; call [`Mlp::zero_grads`] to start afresh
/// (the [`GaussianPolicy`](super::GaussianPolicy) and [`ValueNet`](super::ValueNet) wrappers do).
///
/// # Passes
///
/// [`Mlp::forward`] (inference) and [`Mlp::forward_train`] use separate buffers, so inference
/// between a training forward and its backward does not disturb the backward.
///
/// ```
/// use hippo_rl::nn::Mlp;
/// use rand::SeedableRng;
/// let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(0);
/// let mut net = Mlp::new(3, &[8, 8], 2, 1.0, &mut rng);
/// assert_eq!(net.num_params(), 3 * 8 + 8 + 8 * 8 + 8 + 8 * 2 + 2);
/// let x = [0.1, 0.2, 0.3, -1.0, 0.0, 1.0]; // two rows of three
/// let mut y = [0.0; 4];
/// net.forward_rows(&x, &mut y);
/// assert!(y.iter().all(|v| v.is_finite()));
/// ```
#[derive(Debug, Clone)]
pub struct Mlp<T: Real = f64> {
    /// `[input_dim, hidden.., output_dim]`.
    sizes: Vec<usize>,
    layers: Vec<Layer>,
    params: Vec<T>,
    grads: Vec<T>,
    infer: Workspace<T>,
    train: Workspace<T>,
    /// Rows of the last `forward_train`, `None` before the first one.
    train_rows: Option<usize>,
}

impl Mlp {
    /// A network `input_dim -> hidden[0] -> .. -> output_dim` in `f64` with orthogonal weights
    /// (gain `sqrt(2)` for hidden layers, `output_gain` for the output layer) and zero biases.
    /// [`Mlp::cast`] gives the same network in `f32`.
    ///
    /// Panics if a width is zero.
    #[track_caller]
    pub fn new(input_dim: usize, hidden: &[usize], output_dim: usize, output_gain: f64, rng: &mut dyn Rng) -> Self {
        let mut sizes = Vec::with_capacity(hidden.len() + 2);
        sizes.push(input_dim);
        sizes.extend_from_slice(hidden);
        sizes.push(output_dim);
        assert!(sizes.iter().all(|&w| w > 0), "every layer width must be at least 1, got {sizes:?}");
        let mut layers = Vec::with_capacity(sizes.len() - 1);
        let mut off = 0;
        for w in sizes.windows(2) {
            let (fan_in, fan_out) = (w[0], w[1]);
            layers.push(Layer { fan_in, fan_out, w: off, b: off + fan_in * fan_out });
            off += fan_in * fan_out + fan_out;
        }
        let mut params = vec![0.0; off];
        let last = layers.len() - 1;
        for (l, layer) in layers.iter().enumerate() {
            let gain = if l == last { output_gain } else { std::f64::consts::SQRT_2 };
            let w = orthogonal(layer.fan_in, layer.fan_out, gain, rng);
            for j in 0..layer.fan_out {
                let dst = &mut params[layer.w + j * layer.fan_in..layer.w + (j + 1) * layer.fan_in];
                dst.copy_from_slice(w.col_as_slice(j));
            }
        }
        Mlp {
            sizes,
            layers,
            grads: vec![0.0; off],
            params,
            infer: Workspace::default(),
            train: Workspace::default(),
            train_rows: None,
        }
    }
}

impl<T: Real> Mlp<T> {
    /// The same network in precision `U`: the weights and the kept gradient rounded (to `f32`)
    /// or widened (to `f64`), fresh activation buffers.
    pub fn cast<U: Real>(&self) -> Mlp<U> {
        Mlp {
            sizes: self.sizes.clone(),
            layers: self.layers.clone(),
            params: cast_slice(&self.params),
            grads: cast_slice(&self.grads),
            infer: Workspace::default(),
            train: Workspace::default(),
            train_rows: None,
        }
    }

    /// The precision of this network.
    pub fn precision(&self) -> super::Precision {
        T::PRECISION
    }

    /// Width of an input row.
    pub fn input_dim(&self) -> usize {
        self.sizes[0]
    }

    /// Width of an output row.
    pub fn output_dim(&self) -> usize {
        self.sizes[self.sizes.len() - 1]
    }

    /// `[input_dim, hidden.., output_dim]`.
    pub fn layer_sizes(&self) -> &[usize] {
        &self.sizes
    }

    /// Number of layers with weights (hidden layers plus the output layer).
    pub fn num_layers(&self) -> usize {
        self.layers.len()
    }

    /// Total number of parameters (weights and biases).
    pub fn num_params(&self) -> usize {
        self.params.len()
    }

    /// All parameters, flat (see the type-level docs for the layout).
    pub fn params(&self) -> &[T] {
        &self.params
    }

    /// All parameters, flat and mutable.
    pub fn params_mut(&mut self) -> &mut [T] {
        &mut self.params
    }

    /// Overwrites all parameters from a flat vector of [`Mlp::num_params`] values.
    #[track_caller]
    pub fn set_params(&mut self, params: &[T]) {
        assert_eq!(params.len(), self.params.len(), "expected {} parameters", self.params.len());
        self.params.copy_from_slice(params);
    }

    /// The accumulated gradient, flat, in the layout of [`Mlp::params`].
    pub fn grads(&self) -> &[T] {
        &self.grads
    }

    /// The accumulated gradient, mutable (e.g. to scale it).
    pub fn grads_mut(&mut self) -> &mut [T] {
        &mut self.grads
    }

    /// Multiplies the gradient by `scale` (the global-norm clip factor) and takes one `adam` step.
    pub fn scaled_adam_step(&mut self, adam: &mut super::Adam<T>, scale: f64, lr: f64) {
        let scale = T::from_f64(scale);
        for g in &mut self.grads {
            *g *= scale;
        }
        adam.step(&mut self.params, &self.grads, lr);
    }

    /// Parameters and gradient at once, for an optimiser step.
    pub fn params_and_grads_mut(&mut self) -> (&mut [T], &[T]) {
        (&mut self.params, &self.grads)
    }

    /// Sets the accumulated gradient to zero.
    pub fn zero_grads(&mut self) {
        self.grads.fill(T::from_f64(0.0));
    }

    /// Squared L2 norm of the accumulated gradient (summed in `f64`).
    pub fn grad_sq_norm(&self) -> f64 {
        T::sum_sq(&self.grads)
    }

    /// The weight of layer `l` as a `fan_in x fan_out` view.
    #[track_caller]
    pub fn weight(&self, l: usize) -> MatRef<'_, T> {
        let layer = self.layers[l];
        MatRef::from_column_major_slice(&self.params[layer.w..layer.b], layer.fan_in, layer.fan_out)
    }

    /// The bias of layer `l`.
    #[track_caller]
    pub fn bias(&self, l: usize) -> &[T] {
        let layer = self.layers[l];
        &self.params[layer.b..layer.b + layer.fan_out]
    }

    /// Inference on an `n x input_dim` batch; returns the `n x output_dim` output, valid until the
    /// next call. Leaves what a backward pass needs untouched.
    #[track_caller]
    pub fn forward(&mut self, input: MatRef<'_, T>) -> MatRef<'_, T> {
        self.check_input(input);
        self.forward_filled(input.nrows(), false, |mut x| x.copy_from(input))
    }

    /// Like [`Mlp::forward`], keeping the activations for [`Mlp::backward`].
    #[track_caller]
    pub fn forward_train(&mut self, input: MatRef<'_, T>) -> MatRef<'_, T> {
        self.check_input(input);
        self.forward_filled(input.nrows(), true, |mut x| x.copy_from(input))
    }

    /// Forward pass on `n` rows that `fill` writes straight into the network's `n x input_dim`
    /// input buffer (saving a copy); `train` picks [`Mlp::forward_train`] over [`Mlp::forward`].
    /// The buffer holds stale values on entry: `fill` must write every entry.
    pub fn forward_filled(&mut self, n: usize, train: bool, fill: impl FnOnce(MatMut<'_, T>)) -> MatRef<'_, T> {
        let ws = if train { &mut self.train } else { &mut self.infer };
        ws.ensure(n, &self.sizes, train);
        fill(ws.acts[0].as_mut().subrows_mut(0, n));
        let last = self.layers.len() - 1;
        for (l, layer) in self.layers.iter().enumerate() {
            let w = MatRef::from_column_major_slice(&self.params[layer.w..layer.b], layer.fan_in, layer.fan_out);
            let bias = &self.params[layer.b..layer.b + layer.fan_out];
            let (before, after) = ws.acts.split_at_mut(l + 1);
            let out = &mut after[0];
            if n <= SMALL_BATCH {
                let x = &before[l];
                for i in 0..n {
                    ws.row.clear();
                    ws.row.extend((0..layer.fan_in).map(|k| x[(i, k)]));
                    let wcols = &self.params[layer.w..layer.b];
                    for (j, &b) in bias.iter().enumerate() {
                        out[(i, j)] = b + dot(&ws.row, &wcols[j * layer.fan_in..(j + 1) * layer.fan_in]);
                    }
                }
            } else {
                for (j, &b) in bias.iter().enumerate() {
                    out.col_as_slice_mut(j)[..n].fill(b);
                }
                seq_matmul(out.as_mut().subrows_mut(0, n), Accum::Add, before[l].as_ref().subrows(0, n), w);
            }
            if l < last {
                for j in 0..layer.fan_out {
                    T::tanh_in_place(&mut out.col_as_slice_mut(j)[..n]);
                }
            }
        }
        if train {
            self.train_rows = Some(n);
        }
        ws.acts[last + 1].as_ref().subrows(0, n)
    }

    /// Row-major convenience for inference: `input` holds `n * input_dim` values, `out` receives
    /// `n * output_dim`.
    #[track_caller]
    pub fn forward_rows(&mut self, input: &[T], out: &mut [T]) {
        let (din, dout) = (self.input_dim(), self.output_dim());
        assert_eq!(input.len() % din, 0, "input length {} is not a multiple of {din}", input.len());
        let n = input.len() / din;
        assert_eq!(out.len(), n * dout, "output length does not match {n} rows of {dout}");
        let y = self.forward_filled(n, false, |x| {
            let src = MatRef::from_row_major_slice(input, n, din);
            let mut x = x;
            x.copy_from(src);
        });
        MatMut::from_row_major_slice_mut(out, n, dout).copy_from(y);
    }

    /// Backpropagates `dL/doutput` (`n x output_dim`, `n` the rows of the last
    /// [`Mlp::forward_train`]) and *adds* the parameter gradient to [`Mlp::grads`].
    ///
    /// Panics if there was no training forward pass.
    #[track_caller]
    pub fn backward(&mut self, dout: MatRef<'_, T>) {
        self.backward_impl(dout, None);
    }

    /// Like [`Mlp::backward`], also writing `dL/dinput` (`n x input_dim`) into `dinput`.
    #[track_caller]
    pub fn backward_with_input_grad(&mut self, dout: MatRef<'_, T>, dinput: MatMut<'_, T>) {
        self.backward_impl(dout, Some(dinput));
    }

    /// Backward pass on `dL/doutput` that `fill` writes straight into the network's
    /// `n x output_dim` buffer (every entry; it holds stale values on entry).
    #[track_caller]
    pub fn backward_filled(&mut self, fill: impl FnOnce(MatMut<'_, T>)) {
        let n = self.train_rows.expect("Mlp::backward called before any forward_train");
        let last = self.layers.len() - 1;
        fill(self.train.deltas[last].as_mut().subrows_mut(0, n));
        self.backprop(n, None, Accum::Add);
    }

    /// Like [`Mlp::backward_filled`], but the gradient *replaces* the kept one instead of adding
    /// to it (what zeroing it first and adding would give, without the pass over it).
    #[track_caller]
    pub(crate) fn backward_filled_replacing(&mut self, fill: impl FnOnce(MatMut<'_, T>)) {
        let n = self.train_rows.expect("Mlp::backward called before any forward_train");
        let last = self.layers.len() - 1;
        fill(self.train.deltas[last].as_mut().subrows_mut(0, n));
        self.backprop(n, None, Accum::Replace);
    }

    #[track_caller]
    fn backward_impl(&mut self, dout: MatRef<'_, T>, dinput: Option<MatMut<'_, T>>) {
        let n = self.train_rows.expect("Mlp::backward called before any forward_train");
        assert_eq!(
            (dout.nrows(), dout.ncols()),
            (n, self.output_dim()),
            "dL/doutput must be {n} x {} (the last forward_train)",
            self.output_dim()
        );
        if let Some(dx) = &dinput {
            assert_eq!((dx.nrows(), dx.ncols()), (n, self.input_dim()), "dL/dinput has the wrong shape");
        }
        let last = self.layers.len() - 1;
        self.train.deltas[last].as_mut().subrows_mut(0, n).copy_from(dout);
        self.backprop(n, dinput, Accum::Add);
    }

    /// The backward recursion, with `deltas[last]` already holding dL/doutput; `grad` says whether
    /// the parameter gradient is added to the kept one or replaces it.
    fn backprop(&mut self, n: usize, mut dinput: Option<MatMut<'_, T>>, grad: Accum) {
        let ws = &mut self.train;
        for (l, layer) in self.layers.iter().enumerate().rev() {
            let w = MatRef::from_column_major_slice(&self.params[layer.w..layer.b], layer.fan_in, layer.fan_out);
            let (lower, upper) = ws.deltas.split_at_mut(l);
            let dz = &upper[0];
            // dW += X^T dZ, db += column sums of dZ.
            let (gw, gb) = self.grads[layer.w..layer.b + layer.fan_out].split_at_mut(layer.fan_in * layer.fan_out);
            let gw = MatMut::from_column_major_slice_mut(gw, layer.fan_in, layer.fan_out);
            seq_matmul(gw, grad, ws.acts[l].as_ref().subrows(0, n).transpose(), dz.as_ref().subrows(0, n));
            for (j, g) in gb.iter_mut().enumerate() {
                let s = T::sum(&dz.col_as_slice(j)[..n]);
                match grad {
                    Accum::Add => *g += s,
                    Accum::Replace => *g = s,
                }
            }
            if l > 0 {
                // dA = dZ W^T, then through tanh: dZ_prev = dA * (1 - A^2).
                let prev = &mut lower[l - 1];
                seq_matmul(prev.as_mut().subrows_mut(0, n), Accum::Replace, dz.as_ref().subrows(0, n), w.transpose());
                let a = &ws.acts[l];
                for j in 0..layer.fan_in {
                    tanh_backward(&mut prev.col_as_slice_mut(j)[..n], &a.col_as_slice(j)[..n]);
                }
            } else if let Some(dx) = dinput.take() {
                seq_matmul(dx, Accum::Replace, dz.as_ref().subrows(0, n), w.transpose());
            }
        }
    }

    #[track_caller]
    fn check_input(&self, input: MatRef<'_, T>) {
        assert_eq!(
            input.ncols(),
            self.input_dim(),
            "input has {} columns, the network takes {}",
            input.ncols(),
            self.input_dim()
        );
    }
}

/// Tensors `{prefix}layers.{l}.weight` (`[fan_out, fan_in]`, as a torch `Linear`) and
/// `{prefix}layers.{l}.bias` (`[fan_out]`) for every layer `l`, `F64` or `F32` as `T`: the
/// checkpoint records the precision, and loading one of the other precision is an error.
impl<T: Real> Persist for Mlp<T> {
    fn save_state(&self, prefix: &str, out: &mut Tensors) -> Result<(), CheckpointError> {
        for (l, layer) in self.layers.iter().enumerate() {
            T::insert_tensor(
                out,
                format!("{prefix}layers.{l}.weight"),
                &[layer.fan_out, layer.fan_in],
                &self.params[layer.w..layer.b],
            );
            T::insert_tensor(out, format!("{prefix}layers.{l}.bias"), &[layer.fan_out], self.bias(l));
        }
        Ok(())
    }

    fn load_state(&mut self, prefix: &str, from: &Tensors) -> Result<(), CheckpointError> {
        let mut parts = Vec::with_capacity(2 * self.layers.len());
        for (l, layer) in self.layers.iter().enumerate() {
            let w = T::read_tensor(from, &format!("{prefix}layers.{l}.weight"), &[layer.fan_out, layer.fan_in])?;
            let b = T::read_tensor(from, &format!("{prefix}layers.{l}.bias"), &[layer.fan_out])?;
            parts.push((layer.w, w));
            parts.push((layer.b, b));
        }
        let extra = format!("{prefix}layers.{}.weight", self.layers.len());
        if from.get(&extra).is_some() {
            return Err(CheckpointError::Mismatch(format!(
                "the checkpoint has a tensor `{extra}`: its network has more layers than this one ({})",
                self.layers.len()
            )));
        }
        for (off, v) in parts {
            self.params[off..off + v.len()].copy_from_slice(v);
        }
        self.grads.fill(T::from_f64(0.0));
        self.train_rows = None;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_batches_give_the_rows_of_a_large_one() {
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for hidden in [&[5][..], &[64, 64][..], &[256, 256, 256][..]] {
            let mut net = Mlp::new(13, hidden, 4, 0.7, &mut rng);
            let n = 2 * SMALL_BATCH + 1;
            let x: Vec<f64> = (0..n * 13).map(|i| ((i * 37 % 101) as f64 / 50.0) - 1.0).collect();
            let mut all = vec![0.0; n * 4];
            net.forward_rows(&x, &mut all); // faer's matmul
            for rows in 1..=SMALL_BATCH {
                for start in (0..n - rows).step_by(rows) {
                    let mut part = vec![0.0; rows * 4];
                    net.forward_rows(&x[start * 13..(start + rows) * 13], &mut part); // dot products
                    for (a, b) in part.iter().zip(&all[start * 4..(start + rows) * 4]) {
                        assert!((a - b).abs() <= 1e-12 * (1.0 + b.abs()), "{hidden:?}, rows {rows}: {a} vs {b}");
                    }
                }
            }
        }
    }

    #[test]
    fn dot_sums_every_term() {
        for len in [0, 1, 7, 8, 9, 17, 256] {
            let a: Vec<f64> = (0..len).map(|i| i as f64 + 1.0).collect();
            let b: Vec<f64> = (0..len).map(|i| 0.5 * i as f64 - 2.0).collect();
            let naive: f64 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
            assert!((dot(&a, &b) - naive).abs() <= 1e-12 * (1.0 + naive.abs()), "len {len}");
        }
    }

    use rand::SeedableRng;
    use rand::rngs::ChaCha8Rng;

    fn gram_is(w: MatRef<'_, f64>, gain: f64) {
        // W^T W for tall/square, W W^T for wide.
        let g = if w.nrows() >= w.ncols() { w.transpose() * w } else { w * w.transpose() };
        for i in 0..g.nrows() {
            for j in 0..g.ncols() {
                let e = if i == j { gain * gain } else { 0.0 };
                assert!((g[(i, j)] - e).abs() < 1e-12, "gram[{i},{j}] = {} != {e}", g[(i, j)]);
            }
        }
    }

    #[test]
    fn orthogonal_init_is_orthogonal_with_gain() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for (r, c, gain) in [(5, 5, 1.0), (7, 3, 2.0_f64.sqrt()), (3, 7, 0.01), (64, 1, 1.0), (1, 64, 0.5)] {
            gram_is(orthogonal(r, c, gain, &mut rng).as_ref(), gain);
        }
    }

    #[test]
    fn orthogonal_sign_fix_makes_diag_r_positive() {
        // With the sign fix, Q R' = G for R' having a positive diagonal, so Q^T G has one.
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let q = orthogonal(6, 4, 1.0, &mut rng);
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let g = Mat::<f64>::from_fn(6, 4, |_, _| StandardNormal.sample(&mut rng));
        let r = q.transpose() * &g;
        for j in 0..4 {
            assert!(r[(j, j)] > 0.0);
        }
    }

    #[test]
    fn layers_get_their_gains_and_zero_biases() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let net = Mlp::new(10, &[16, 8], 2, 0.01, &mut rng);
        assert_eq!(net.num_layers(), 3);
        gram_is(net.weight(0), 2.0_f64.sqrt());
        gram_is(net.weight(1), 2.0_f64.sqrt());
        gram_is(net.weight(2), 0.01);
        for l in 0..3 {
            assert!(net.bias(l).iter().all(|&b| b == 0.0));
        }
        assert_eq!(net.num_params(), 10 * 16 + 16 + 16 * 8 + 8 + 8 * 2 + 2);
    }

    #[test]
    fn forward_matches_a_hand_computation() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut net = Mlp::new(2, &[3], 1, 1.0, &mut rng);
        let p: Vec<f64> = (0..net.num_params()).map(|i| 0.1 * i as f64 - 0.4).collect();
        net.set_params(&p);
        // W0 (2x3) column-major at 0..6, b0 at 6..9, W1 (3x1) at 9..12, b1 at 12.
        let x = [0.7, -0.3];
        let mut h = [0.0; 3];
        for (j, h) in h.iter_mut().enumerate() {
            *h = (x[0] * p[2 * j] + x[1] * p[2 * j + 1] + p[6 + j]).tanh();
        }
        let y = h[0] * p[9] + h[1] * p[10] + h[2] * p[11] + p[12];
        let mut out = [0.0];
        net.forward_rows(&x, &mut out);
        assert!((out[0] - y).abs() < 1e-14);
    }

    #[test]
    fn batches_of_any_size_agree_row_by_row() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut net = Mlp::new(4, &[8], 3, 1.0, &mut rng);
        let x: Vec<f64> = (0..7 * 4).map(|i| (i as f64 * 0.37).sin()).collect();
        let mut all = vec![0.0; 7 * 3];
        net.forward_rows(&x, &mut all);
        for i in 0..7 {
            let mut one = [0.0; 3];
            net.forward_rows(&x[i * 4..(i + 1) * 4], &mut one);
            for j in 0..3 {
                assert!((one[j] - all[i * 3 + j]).abs() < 1e-14);
            }
        }
    }

    #[test]
    fn inference_does_not_disturb_the_training_cache() {
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let mut net = Mlp::new(3, &[5], 2, 1.0, &mut rng);
        let x = Mat::<f64>::from_fn(4, 3, |i, j| (i * 3 + j) as f64 * 0.1);
        let dy = Mat::<f64>::from_fn(4, 2, |i, j| i as f64 - j as f64);
        net.forward_train(x.as_ref());
        net.backward(dy.as_ref());
        let g1 = net.grads().to_vec();
        net.zero_grads();
        net.forward_train(x.as_ref());
        let other = Mat::<f64>::from_fn(9, 3, |i, j| (i + j) as f64);
        net.forward(other.as_ref());
        net.backward(dy.as_ref());
        assert_eq!(g1, net.grads());
    }

    #[test]
    fn backward_accumulates_until_zeroed() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut net = Mlp::new(3, &[4], 1, 1.0, &mut rng);
        let x = Mat::<f64>::from_fn(2, 3, |i, j| (i + 2 * j) as f64 * 0.3 - 0.5);
        let dy = Mat::<f64>::from_fn(2, 1, |i, _| 1.0 + i as f64);
        net.forward_train(x.as_ref());
        net.backward(dy.as_ref());
        let once = net.grads().to_vec();
        net.backward(dy.as_ref());
        for (a, b) in net.grads().iter().zip(&once) {
            assert!((a - 2.0 * b).abs() < 1e-14);
        }
        net.zero_grads();
        assert_eq!(net.grad_sq_norm(), 0.0);
    }

    #[test]
    #[should_panic(expected = "before any forward_train")]
    fn backward_without_forward_panics() {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let mut net = Mlp::new(2, &[2], 1, 1.0, &mut rng);
        net.backward(Mat::<f64>::zeros(1, 1).as_ref());
    }
}
