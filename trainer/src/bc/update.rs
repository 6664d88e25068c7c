//! Behaviour cloning's data and its gradient steps: the aggregated datasets, the
//! observation normaliser fixed after warm-up, the frozen extractor's features of the
//! stored inputs, and the Adam steps on ‖π(s) − a*‖².

use candle_core::{Device, Tensor};
use policy_core::arch::{ACTION_DIM, FEATURE_DIM, Head, OBS_DIM};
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

/// The frozen feature extractor's output for each stored input of each head, computed
/// once per input instead of once per minibatch draw (with the features frozen, the
/// extractor's forward pass is nearly all of a head's gradient step). Each input is
/// passed through alone, so its cached features do not depend on when they were computed:
/// a resumed run caches the same numbers. Only valid while the extractor does not change:
/// a gradient step that trains it empties the cache.
#[derive(Default)]
pub(super) struct FeatureCache {
    per_head: [Vec<[f32; FEATURE_DIM]>; Head::COUNT],
}

impl FeatureCache {
    /// The cached features of `head`'s inputs, extended to cover all of `data`.
    fn extend(
        &mut self,
        model: &Model,
        head: Head,
        data: &[(Input, Action)],
    ) -> candle_core::Result<&[[f32; FEATURE_DIM]]> {
        let cached = &mut self.per_head[head.index()];
        for (input, _) in &data[cached.len().min(data.len())..] {
            let f = model.features(&model::batch_tensor(std::slice::from_ref(input))?)?;
            let row: Vec<f32> = f.flatten_all()?.to_vec1()?;
            let row: [f32; FEATURE_DIM] = row
                .try_into()
                .map_err(|_| candle_core::Error::Msg("feature width".into()))?;
            cached.push(row);
        }
        Ok(&cached[..data.len()])
    }

    fn clear(&mut self) {
        self.per_head.iter_mut().for_each(Vec::clear);
    }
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
    /// Frozen features come from `cache` (extended to the new inputs); steps that train
    /// the extractor empty it.
    ///
    /// # Errors
    /// A tensor error.
    pub fn run(
        &self,
        data: &[(Input, Action)],
        cache: &mut FeatureCache,
        rng: &mut ChaCha8Rng,
        opt: &mut ResumableAdamW,
    ) -> Result<f32> {
        if data.is_empty() {
            return Ok(0.0);
        }
        let frozen = if self.frozen {
            Some(cache.extend(self.model, self.head, data)?)
        } else {
            cache.clear();
            None
        };
        let mut total = 0.0f32;
        for _ in 0..self.config.updates_per_episode {
            let n = self.config.batch_size.min(data.len());
            let picks: Vec<usize> = (0..n).map(|_| rng.random_range(0..data.len())).collect();
            let labels: Vec<f32> = picks.iter().flat_map(|&i| data[i].1).collect();
            let noise: Vec<f32> = (0..n * ACTION_DIM)
                .map(|_| rng.sample::<f32, _>(StandardNormal))
                .collect();
            let features = match frozen {
                Some(cached) => {
                    let rows: Vec<f32> = picks.iter().flat_map(|&i| cached[i]).collect();
                    Tensor::from_vec(rows, (n, FEATURE_DIM), &Device::Cpu)?
                }
                None => {
                    let inputs: Vec<Input> = picks.iter().map(|&i| data[i].0).collect();
                    self.model.features(&model::batch_tensor(&inputs)?)?
                }
            };
            let loss = self.loss(&features, labels, noise)?;
            opt.backward_step(&loss)?;
            total += loss.to_scalar::<f32>()?;
        }
        Ok(total / self.config.updates_per_episode as f32)
    }

    /// The mean over the batch of ‖tanh(μ + σ·ε) − a*‖², from the batch's features.
    fn loss(&self, f: &Tensor, labels: Vec<f32>, noise: Vec<f32>) -> candle_core::Result<Tensor> {
        let n = f.dim(0)?;
        let (mean, log_std) = self.model.head(self.head, f)?;
        let eps = Tensor::from_vec(noise, (n, ACTION_DIM), &Device::Cpu)?;
        let action = mean.add(&log_std.exp()?.mul(&eps)?)?.tanh()?;
        let target = Tensor::from_vec(labels, (n, ACTION_DIM), &Device::Cpu)?;
        action.sub(&target)?.sqr()?.sum(1)?.mean_all()
    }
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;

    use super::*;

    fn data(n: usize) -> Vec<(Input, Action)> {
        (0..n)
            .map(|i| {
                let x = std::array::from_fn(|k| ((i * 7 + k) % 11) as f32 * 0.1 - 0.5);
                (x, [0.1, -0.2, 0.3, 0.0, 0.5])
            })
            .collect()
    }

    #[test]
    fn frozen_steps_read_each_inputs_features_from_the_cache_until_the_extractor_trains() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let model = Model::new(&mut rng, &[0.0; OBS_DIM], &[1.0; OBS_DIM]).unwrap();
        let config = BcConfig {
            updates_per_episode: 2,
            batch_size: 4,
            ..BcConfig::default()
        };
        let update = |head, frozen| Update {
            model: &model,
            config: &config,
            head,
            frozen,
        };
        let params = candle_nn::ParamsAdamW::default();
        let mut cache = FeatureCache::default();
        let grasp = data(6);
        let mut opt = ResumableAdamW::new(
            model.part_vars(policy_core::arch::Part::Head(Head::Grasp)),
            params.clone(),
        )
        .unwrap();
        update(Head::Grasp, true)
            .run(&grasp, &mut cache, &mut rng, &mut opt)
            .unwrap();
        let cached = &cache.per_head[Head::Grasp.index()];
        assert_eq!(cached.len(), grasp.len());
        for ((input, _), row) in grasp.iter().zip(cached) {
            let f = model
                .features(&model::batch_tensor(&[*input]).unwrap())
                .unwrap();
            assert_eq!(
                f.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
                row.to_vec()
            );
        }
        // New inputs extend the cache; the old rows stay as they were.
        let first = cached.clone();
        let more = data(9);
        update(Head::Grasp, true)
            .run(&more, &mut cache, &mut rng, &mut opt)
            .unwrap();
        assert_eq!(cache.per_head[Head::Grasp.index()].len(), 9);
        assert_eq!(cache.per_head[Head::Grasp.index()][..6], first[..]);
        // A step that trains the extractor empties every head's cache.
        let mut vars = model.part_vars(policy_core::arch::Part::Head(Head::Approach));
        vars.extend(model.part_vars(policy_core::arch::Part::Features));
        let mut opt = ResumableAdamW::new(vars, params).unwrap();
        update(Head::Approach, false)
            .run(&data(5), &mut cache, &mut rng, &mut opt)
            .unwrap();
        assert!(cache.per_head.iter().all(Vec::is_empty));
    }
}
