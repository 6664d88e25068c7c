//! Behaviour cloning's data and its gradient steps: the aggregated datasets, the
//! observation normaliser fixed after warm-up, and the Adam steps on ‖π(s) − a*‖².

use candle_core::{Device, Tensor};
use policy_core::arch::{ACTION_DIM, Head, OBS_DIM};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use super::config::BcConfig;
use crate::error::Result;
use crate::expert::{Action, Input};
use crate::model::{self, Model};
use crate::optim::ResumableAdamW;

/// Aggregated (input, expert label) pairs per head.
#[derive(Default)]
pub(super) struct Datasets {
    pub per_head: [Vec<(Input, Action)>; Head::COUNT],
}

/// Mean and std of each input dimension over `inputs` (std floored to stay invertible).
pub(super) fn normaliser(inputs: &[Input]) -> (Vec<f32>, Vec<f32>) {
    let n = inputs.len().max(1) as f64;
    let mut mean = vec![0.0f64; OBS_DIM];
    for x in inputs {
        for (m, v) in mean.iter_mut().zip(x) {
            *m += f64::from(*v) / n;
        }
    }
    let mut var = vec![0.0f64; OBS_DIM];
    for x in inputs {
        for ((s, v), m) in var.iter_mut().zip(x).zip(&mean) {
            *s += (f64::from(*v) - m).powi(2) / n;
        }
    }
    let std = var.iter().map(|v| (v.sqrt() as f32).max(1e-4)).collect();
    (mean.iter().map(|m| *m as f32).collect(), std)
}

/// How one stage's gradient steps are taken.
pub(super) struct Update<'a> {
    pub model: &'a Model,
    pub config: &'a BcConfig,
    pub head: Head,
    /// The features are frozen (only the head learns).
    pub frozen: bool,
}

impl Update<'_> {
    /// `updates_per_episode` Adam steps on minibatches drawn from `data` with `rng`, the
    /// learner's action sampled through its std (reparameterised); returns the mean loss.
    ///
    /// # Errors
    /// A tensor error.
    pub fn run(
        &self,
        data: &[(Input, Action)],
        rng: &mut ChaCha8Rng,
        opt: &mut ResumableAdamW,
    ) -> Result<f32> {
        if data.is_empty() {
            return Ok(0.0);
        }
        let mut total = 0.0f32;
        for _ in 0..self.config.updates_per_episode {
            let n = self.config.batch_size.min(data.len());
            let picks: Vec<usize> = (0..n).map(|_| rng.random_range(0..data.len())).collect();
            let inputs: Vec<Input> = picks.iter().map(|&i| data[i].0).collect();
            let labels: Vec<f32> = picks.iter().flat_map(|&i| data[i].1).collect();
            let noise: Vec<f32> = (0..n * ACTION_DIM)
                .map(|_| rng.sample::<f32, _>(StandardNormal))
                .collect();
            let loss = self.loss(&inputs, labels, noise)?;
            opt.backward_step(&loss)?;
            total += loss.to_scalar::<f32>()?;
        }
        Ok(total / self.config.updates_per_episode as f32)
    }

    /// The mean over the batch of ‖tanh(μ + σ·ε) − a*‖².
    fn loss(
        &self,
        inputs: &[Input],
        labels: Vec<f32>,
        noise: Vec<f32>,
    ) -> candle_core::Result<Tensor> {
        let n = inputs.len();
        let x = model::batch_tensor(inputs)?;
        let mut f = self.model.features(&x)?;
        if self.frozen {
            f = f.detach();
        }
        let (mean, log_std) = self.model.head(self.head, &f)?;
        let eps = Tensor::from_vec(noise, (n, ACTION_DIM), &Device::Cpu)?;
        let action = mean.add(&log_std.exp()?.mul(&eps)?)?.tanh()?;
        let target = Tensor::from_vec(labels, (n, ACTION_DIM), &Device::Cpu)?;
        action.sub(&target)?.sqr()?.sum(1)?.mean_all()
    }
}
