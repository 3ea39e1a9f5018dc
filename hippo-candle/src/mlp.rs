//! A `tanh` multi-layer perceptron on candle tensors, with its weights as candle `Var`s.

use crate::flat::to_flat;
use candle_core::{Device, Result, Tensor, Var};
use hippo_rl::checkpoint::{CheckpointError, Tensors};

/// One layer's values, `(W, b)`, `W` row-major `fan_in x fan_out`.
pub(crate) type Layer = (Vec<f64>, Vec<f64>);
use rand::Rng;
use rand_distr::{Distribution, Uniform};

/// `input -> hidden.. -> output`: `Y = X W + b` per layer, `tanh` after every hidden layer, linear
/// output. `W` is `fan_in x fan_out`, so a batch is one sample per row.
#[derive(Debug, Clone)]
pub struct CandleMlp {
    sizes: Vec<usize>,
    /// `(W, b)` per layer.
    layers: Vec<(Var, Var)>,
}

impl CandleMlp {
    /// Widths `[input, hidden.., output]`; weights uniform in `+-1/sqrt(fan_in)` (the output
    /// layer's times `output_gain`), biases 0.
    ///
    /// Panics if there are fewer than two widths or a width is 0; errors if candle cannot make
    /// the tensors, or `output_gain` is not finite.
    #[track_caller]
    pub fn new(sizes: &[usize], output_gain: f64, rng: &mut dyn Rng, device: &Device) -> Result<Self> {
        assert!(
            sizes.len() >= 2 && sizes.iter().all(|&w| w > 0),
            "widths must be >= 1, at least two of them: {sizes:?}"
        );
        let last = sizes.len() - 2;
        let mut layers = Vec::with_capacity(sizes.len() - 1);
        for (l, w) in sizes.windows(2).enumerate() {
            let bound = 1.0 / (w[0] as f64).sqrt() * if l == last { output_gain } else { 1.0 };
            let u = Uniform::new_inclusive(-bound, bound).map_err(candle_core::Error::wrap)?;
            let weights: Vec<f64> = (0..w[0] * w[1]).map(|_| u.sample(rng)).collect();
            layers.push((Var::from_vec(weights, (w[0], w[1]), device)?, Var::from_vec(vec![0.0; w[1]], w[1], device)?));
        }
        Ok(CandleMlp { sizes: sizes.to_vec(), layers })
    }

    /// A network with the given layers: `(W, b)` with `W` row-major `fan_in x fan_out`.
    ///
    /// Panics if the shapes do not chain; errors if candle cannot make the tensors.
    #[track_caller]
    pub fn from_layers(layers: &[(Vec<f64>, Vec<f64>)], input_dim: usize, device: &Device) -> Result<Self> {
        let mut sizes = vec![input_dim];
        let mut vars = Vec::with_capacity(layers.len());
        for (w, b) in layers {
            let fan_in = sizes[sizes.len() - 1];
            assert!(
                !b.is_empty() && w.len() == fan_in * b.len(),
                "layer {} does not chain: {} weights, {} biases, fan-in {fan_in}",
                vars.len(),
                w.len(),
                b.len()
            );
            vars.push((
                Var::from_vec(w.clone(), (fan_in, b.len()), device)?,
                Var::from_vec(b.clone(), b.len(), device)?,
            ));
            sizes.push(b.len());
        }
        assert!(!vars.is_empty(), "a network needs at least one layer");
        Ok(CandleMlp { sizes, layers: vars })
    }

    /// A copy of a reference [`hippo_rl::nn::Mlp`]'s weights.
    pub fn from_reference(net: &hippo_rl::nn::Mlp, device: &Device) -> Result<Self> {
        let layers: Vec<(Vec<f64>, Vec<f64>)> = (0..net.num_layers())
            .map(|l| {
                let w = net.weight(l);
                let mut rows = Vec::with_capacity(w.nrows() * w.ncols());
                for i in 0..w.nrows() {
                    for j in 0..w.ncols() {
                        rows.push(w[(i, j)]);
                    }
                }
                (rows, net.bias(l).to_vec())
            })
            .collect();
        CandleMlp::from_layers(&layers, net.input_dim(), device)
    }

    /// `[input, hidden.., output]`.
    pub fn sizes(&self) -> &[usize] {
        &self.sizes
    }

    /// Every weight and bias, layer by layer (`W` then `b`).
    pub fn vars(&self) -> Vec<Var> {
        self.layers.iter().flat_map(|(w, b)| [w.clone(), b.clone()]).collect()
    }

    /// The output for a batch `x` (`n x input`), as a graph candle can differentiate.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut h = x.clone();
        let last = self.layers.len() - 1;
        for (l, (w, b)) in self.layers.iter().enumerate() {
            h = h.matmul(w.as_tensor())?.broadcast_add(b.as_tensor())?;
            if l < last {
                h = h.tanh()?;
            }
        }
        Ok(h)
    }

    /// The parameters flat in the layout of [`hippo_rl::nn::Mlp::params`] (per layer, `W`
    /// column-major, then `b`), taken from `get(var)` (the weights themselves, or their gradients).
    pub(crate) fn flat(&self, mut get: impl FnMut(&Var) -> Option<Tensor>) -> Result<Vec<f64>> {
        let mut out = Vec::new();
        for (w, b) in &self.layers {
            let (fan_in, fan_out) = w.as_tensor().dims2()?;
            for (var, len) in [(w, fan_in * fan_out), (b, fan_out)] {
                match get(var) {
                    Some(t) => out.extend(to_flat(&[t])?),
                    None => out.extend(std::iter::repeat_n(0.0, len)),
                }
            }
        }
        Ok(out)
    }

    /// Tensors `{prefix}layers.{l}.weight` (`[fan_out, fan_in]`) and `{prefix}layers.{l}.bias`,
    /// as [`hippo_rl::nn::Mlp`] writes them.
    pub(crate) fn save(&self, prefix: &str, out: &mut Tensors) -> Result<()> {
        for (l, (w, b)) in self.layers.iter().enumerate() {
            let (fan_in, fan_out) = w.as_tensor().dims2()?;
            let rows = to_flat(std::slice::from_ref(w.as_tensor()))?;
            out.insert_f64(format!("{prefix}layers.{l}.weight"), &[fan_out, fan_in], &rows);
            out.insert_f64(format!("{prefix}layers.{l}.bias"), &[fan_out], &b.as_tensor().to_vec1::<f64>()?);
        }
        Ok(())
    }

    /// The layers [`CandleMlp::save`] wrote under `prefix`, every name and shape checked, as
    /// `(W, b)` in the layout of [`CandleMlp::from_layers`]. Changes nothing.
    pub(crate) fn read(&self, prefix: &str, from: &Tensors) -> std::result::Result<Vec<Layer>, CheckpointError> {
        let mut out = Vec::with_capacity(self.layers.len());
        for (l, w) in self.sizes.windows(2).enumerate() {
            let (fan_in, fan_out) = (w[0], w[1]);
            let rows = from.f64(&format!("{prefix}layers.{l}.weight"), &[fan_out, fan_in])?;
            let bias = from.f64(&format!("{prefix}layers.{l}.bias"), &[fan_out])?;
            let mut weights = vec![0.0; fan_in * fan_out];
            for j in 0..fan_out {
                for i in 0..fan_in {
                    weights[i * fan_out + j] = rows[j * fan_in + i];
                }
            }
            out.push((weights, bias.to_vec()));
        }
        Ok(out)
    }

    /// Sets the weights to `layers` (from [`CandleMlp::read`]); makes every tensor before it sets one.
    pub(crate) fn set_layers(&self, layers: &[Layer]) -> Result<()> {
        let device = self.layers[0].0.device().clone();
        let mut made = Vec::with_capacity(layers.len());
        for ((w, b), (wv, _)) in layers.iter().zip(&self.layers) {
            let shape = wv.as_tensor().dims2()?;
            made.push((Tensor::from_slice(w, shape, &device)?, Tensor::from_slice(b, b.len(), &device)?));
        }
        for ((w, b), (wv, bv)) in made.iter().zip(&self.layers) {
            wv.set(w)?;
            bv.set(b)?;
        }
        Ok(())
    }
}
