//! Tensors to and from the reference nets' flat parameter layout, where a weight matrix
//! (`fan_in x fan_out` here) is stored column by column, i.e. its transpose row by row.

use candle_core::{Result, Tensor};

/// The values of `ts`, one after another, each matrix transposed.
pub(crate) fn to_flat(ts: &[Tensor]) -> Result<Vec<f64>> {
    let mut out = Vec::with_capacity(ts.iter().map(Tensor::elem_count).sum());
    for t in ts {
        let t = if t.rank() == 2 { t.t()? } else { t.clone() };
        out.extend(t.flatten_all()?.to_vec1::<f64>()?);
    }
    Ok(out)
}

/// Tensors shaped like `like` from `flat` (the layout of [`to_flat`]); errors if the lengths differ.
pub(crate) fn from_flat(flat: &[f64], like: &[Tensor]) -> Result<Vec<Tensor>> {
    let need: usize = like.iter().map(Tensor::elem_count).sum();
    if flat.len() != need {
        return Err(candle_core::Error::msg(format!("{} values for tensors that hold {need}", flat.len())));
    }
    let mut at = 0;
    let mut out = Vec::with_capacity(like.len());
    for t in like {
        let n = t.elem_count();
        let chunk = &flat[at..at + n];
        at += n;
        let x = match t.dims() {
            &[rows, cols] => Tensor::from_slice(chunk, (cols, rows), t.device())?.t()?.contiguous()?,
            dims => Tensor::from_slice(chunk, dims, t.device())?,
        };
        out.push(x);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn the_flat_layout_is_column_major_and_round_trips() {
        let w = Tensor::from_vec(vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0], (2, 3), &Device::Cpu).unwrap();
        let b = Tensor::from_vec(vec![7.0, 8.0, 9.0], 3, &Device::Cpu).unwrap();
        let flat = to_flat(&[w.clone(), b.clone()]).unwrap();
        assert_eq!(flat, [1.0, 4.0, 2.0, 5.0, 3.0, 6.0, 7.0, 8.0, 9.0]);
        let back = from_flat(&flat, &[w.clone(), b.clone()]).unwrap();
        assert_eq!(back[0].to_vec2::<f64>().unwrap(), w.to_vec2::<f64>().unwrap());
        assert_eq!(back[1].to_vec1::<f64>().unwrap(), b.to_vec1::<f64>().unwrap());
        assert!(from_flat(&flat[1..], &[w, b]).is_err());
    }
}
