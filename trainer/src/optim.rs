//! candle-nn's AdamW with its state in reach, so `--resume` can restore it.
//!
//! `candle_nn::AdamW` keeps its moment buffers and step counter private, and candle-nn
//! 0.11 offers no way to save or load them; a resumed run would restart Adam cold and
//! diverge from the uninterrupted one. [`ResumableAdamW`] performs the very same tensor
//! operations in the same order (the test below holds it bit-identical to
//! `candle_nn::AdamW` over many steps) and adds [`ResumableAdamW::state`] /
//! [`ResumableAdamW::restore`]. Gradients still come from candle's backpropagation.

use candle_core::backprop::GradStore;
use candle_core::{Result, Tensor, Var};
use candle_nn::ParamsAdamW;

/// The optimiser's state: step count and the two moments of every parameter, in the
/// order the parameters were given.
#[derive(Clone, Debug)]
pub struct AdamState {
    pub step: usize,
    pub first_moments: Vec<Tensor>,
    pub second_moments: Vec<Tensor>,
}

struct Slot {
    var: Var,
    first_moment: Var,
    second_moment: Var,
}

/// AdamW (decoupled weight decay, bias-corrected), as candle-nn computes it.
pub struct ResumableAdamW {
    slots: Vec<Slot>,
    step: usize,
    params: ParamsAdamW,
}

impl ResumableAdamW {
    /// Zero moments for every float parameter in `vars`.
    ///
    /// # Errors
    /// A tensor error allocating the moments.
    pub fn new(vars: Vec<Var>, params: ParamsAdamW) -> Result<ResumableAdamW> {
        let slots = vars
            .into_iter()
            .filter(|v| v.dtype().is_float())
            .map(|var| {
                let zeros = || Var::zeros(var.shape(), var.dtype(), var.device());
                Ok(Slot {
                    first_moment: zeros()?,
                    second_moment: zeros()?,
                    var,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(ResumableAdamW {
            slots,
            step: 0,
            params,
        })
    }

    /// Sets the learning rate of the following steps (a schedule's current value).
    pub fn set_learning_rate(&mut self, lr: f64) {
        self.params.lr = lr;
    }

    /// One AdamW step on the parameters `grads` has gradients for.
    ///
    /// # Errors
    /// A tensor error in the update.
    pub fn step(&mut self, grads: &GradStore) -> Result<()> {
        self.step += 1;
        let p = &self.params;
        let step = self.step as i32;
        let scale_m = 1f64 / (1f64 - p.beta1.powi(step));
        let scale_v = 1f64 / (1f64 - p.beta2.powi(step));
        for slot in &self.slots {
            let Some(g) = grads.get(&slot.var) else {
                continue;
            };
            let next_m = ((slot.first_moment.as_tensor() * p.beta1)? + (g * (1.0 - p.beta1))?)?;
            let next_v =
                ((slot.second_moment.as_tensor() * p.beta2)? + (g.sqr()? * (1.0 - p.beta2))?)?;
            let m_hat = (&next_m * scale_m)?;
            let v_hat = (&next_v * scale_v)?;
            let decayed = (slot.var.as_tensor() * (1f64 - p.lr * p.weight_decay))?;
            let adjusted = (m_hat / (v_hat.sqrt()? + p.eps)?)?;
            let next_theta = (decayed - (adjusted * p.lr)?)?;
            slot.first_moment.set(&next_m)?;
            slot.second_moment.set(&next_v)?;
            slot.var.set(&next_theta)?;
        }
        Ok(())
    }

    /// Backpropagates `loss` and steps.
    ///
    /// # Errors
    /// A tensor error in backpropagation or the update.
    pub fn backward_step(&mut self, loss: &Tensor) -> Result<()> {
        self.step(&loss.backward()?)
    }

    /// A copy of the state (independent of later steps).
    ///
    /// # Errors
    /// A tensor error copying the moments.
    pub fn state(&self) -> Result<AdamState> {
        let copy = |v: &Var| v.as_tensor().copy();
        Ok(AdamState {
            step: self.step,
            first_moments: self
                .slots
                .iter()
                .map(|s| copy(&s.first_moment))
                .collect::<Result<_>>()?,
            second_moments: self
                .slots
                .iter()
                .map(|s| copy(&s.second_moment))
                .collect::<Result<_>>()?,
        })
    }

    /// Puts a saved state back; the shapes must match the parameters.
    ///
    /// # Errors
    /// A state with another number or shape of parameters.
    pub fn restore(&mut self, state: &AdamState) -> Result<()> {
        let n = self.slots.len();
        if state.first_moments.len() != n || state.second_moments.len() != n {
            return Err(candle_core::Error::Msg(format!(
                "optimiser state has {} / {} moments for {n} parameters",
                state.first_moments.len(),
                state.second_moments.len()
            )));
        }
        for ((slot, m), v) in self
            .slots
            .iter()
            .zip(&state.first_moments)
            .zip(&state.second_moments)
        {
            slot.first_moment.set(m)?;
            slot.second_moment.set(v)?;
        }
        self.step = state.step;
        Ok(())
    }
}

/// Scales the gradients of `vars` so their global L2 norm is at most `max_norm`.
///
/// # Errors
/// A tensor error.
pub fn clip_grad_norm(
    grads: &mut GradStore,
    vars: &[Var],
    max_norm: f64,
) -> candle_core::Result<f64> {
    let mut total = 0.0f64;
    for v in vars {
        if let Some(g) = grads.get(v.as_tensor()) {
            total += f64::from(g.sqr()?.sum_all()?.to_scalar::<f32>()?);
        }
    }
    let norm = total.sqrt();
    if norm > max_norm {
        let scale = max_norm / (norm + 1e-6);
        for v in vars {
            if let Some(g) = grads.remove(v.as_tensor()) {
                grads.insert(v.as_tensor(), (g * scale)?);
            }
        }
    }
    Ok(norm)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;
    use candle_nn::Optimizer;

    fn quadratic_loss(w: &Var, target: &Tensor) -> Result<Tensor> {
        w.as_tensor().sub(target)?.sqr()?.sum_all()
    }

    fn params() -> ParamsAdamW {
        ParamsAdamW {
            lr: 0.05,
            weight_decay: 0.01,
            ..ParamsAdamW::default()
        }
    }

    #[test]
    fn matches_candle_adamw_bit_for_bit() -> Result<()> {
        let init = Tensor::new(&[[0.3f32, -1.2, 2.0], [0.0, 0.7, -0.4]], &Device::Cpu)?;
        let target = Tensor::new(&[[1.0f32, 0.5, -0.5], [2.0, -1.0, 0.25]], &Device::Cpu)?;
        let ours = Var::from_tensor(&init)?;
        let theirs = Var::from_tensor(&init)?;
        let mut mine = ResumableAdamW::new(vec![ours.clone()], params())?;
        let mut reference = candle_nn::AdamW::new(vec![theirs.clone()], params())?;
        for _ in 0..50 {
            mine.backward_step(&quadratic_loss(&ours, &target)?)?;
            reference.backward_step(&quadratic_loss(&theirs, &target)?)?;
        }
        let a = ours.as_tensor().flatten_all()?.to_vec1::<f32>()?;
        let b = theirs.as_tensor().flatten_all()?.to_vec1::<f32>()?;
        assert_eq!(a, b);
        assert_ne!(a, init.flatten_all()?.to_vec1::<f32>()?);
        Ok(())
    }

    #[test]
    fn restored_state_continues_exactly() -> Result<()> {
        let init = Tensor::new(&[0.5f32, -0.5, 1.5], &Device::Cpu)?;
        let target = Tensor::new(&[-1.0f32, 2.0, 0.0], &Device::Cpu)?;
        let straight = Var::from_tensor(&init)?;
        let mut opt = ResumableAdamW::new(vec![straight.clone()], params())?;
        for _ in 0..10 {
            opt.backward_step(&quadratic_loss(&straight, &target)?)?;
        }
        let saved_weights = straight.as_tensor().copy()?;
        let saved = opt.state()?;
        for _ in 0..10 {
            opt.backward_step(&quadratic_loss(&straight, &target)?)?;
        }
        // A fresh optimiser over a fresh variable, restored from step 10.
        let resumed = Var::from_tensor(&saved_weights)?;
        let mut again = ResumableAdamW::new(vec![resumed.clone()], params())?;
        again.restore(&saved)?;
        for _ in 0..10 {
            again.backward_step(&quadratic_loss(&resumed, &target)?)?;
        }
        assert_eq!(
            straight.as_tensor().to_vec1::<f32>()?,
            resumed.as_tensor().to_vec1::<f32>()?
        );
        // Without the restore the continuation differs (a cold Adam restarts its bias
        // correction), so the test above can fail.
        let cold = Var::from_tensor(&saved_weights)?;
        let mut cold_opt = ResumableAdamW::new(vec![cold.clone()], params())?;
        for _ in 0..10 {
            cold_opt.backward_step(&quadratic_loss(&cold, &target)?)?;
        }
        assert_ne!(
            straight.as_tensor().to_vec1::<f32>()?,
            cold.as_tensor().to_vec1::<f32>()?
        );
        Ok(())
    }

    #[test]
    fn restore_rejects_a_state_of_another_shape() -> Result<()> {
        let var = Var::from_tensor(&Tensor::new(&[1.0f32], &Device::Cpu)?)?;
        let mut opt = ResumableAdamW::new(vec![var], params())?;
        let empty = AdamState {
            step: 3,
            first_moments: vec![],
            second_moments: vec![],
        };
        assert!(opt.restore(&empty).is_err());
        Ok(())
    }
}
