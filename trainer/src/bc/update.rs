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
/// extractor's forward pass is nearly all of a head's gradient step). candle's CPU matrix
/// product gives each row the same bits in any batch of at least [`SAME_BITS_ROWS`] rows
/// (one or two rows take another path), so inputs are passed through in such batches: a
/// cached row is bit for bit the row a minibatch would have computed, training is the
/// same as without the cache, and a resumed run caches the same numbers (tested). Only
/// valid while the extractor does not change: a gradient step that trains it empties the
/// cache.
#[derive(Default)]
pub(super) struct FeatureCache {
    per_head: [Vec<[f32; FEATURE_DIM]>; Head::COUNT],
}

/// The smallest batch whose rows get the bits they get in a full minibatch.
pub(super) const SAME_BITS_ROWS: usize = 3;

/// Inputs passed through the extractor at once when the cache grows.
const CACHE_BATCH: usize = 256;

impl FeatureCache {
    /// The cached features of `head`'s inputs, extended to cover all of `data`; `None`
    /// when `data` is too small for a batch with minibatch bits.
    fn extend(
        &mut self,
        model: &Model,
        head: Head,
        data: &[(Input, Action)],
    ) -> candle_core::Result<Option<&[[f32; FEATURE_DIM]]>> {
        if data.len() < SAME_BITS_ROWS {
            return Ok(None);
        }
        let cached = &mut self.per_head[head.index()];
        while cached.len() < data.len() {
            let start = cached.len();
            let end = (start + CACHE_BATCH).min(data.len());
            // Too few new inputs for a batch of their own: pass some cached ones again.
            let from = start.min(end.saturating_sub(SAME_BITS_ROWS));
            let inputs: Vec<Input> = data[from..end].iter().map(|(x, _)| *x).collect();
            let rows = model
                .features(&model::batch_tensor(&inputs)?)?
                .to_vec2::<f32>()?;
            for row in &rows[start - from..] {
                let row: [f32; FEATURE_DIM] = row
                    .as_slice()
                    .try_into()
                    .map_err(|_| candle_core::Error::Msg("feature width".into()))?;
                cached.push(row);
            }
        }
        Ok(Some(&cached[..data.len()]))
    }

    fn clear(&mut self) {
        self.per_head.iter_mut().for_each(Vec::clear);
    }
}

/// The least std of an absolute position (gripper, block, goal; metres) in the
/// normaliser. Inputs are clipped at ±[`crate::model::OBS_CLIP`] std after normalising,
/// and the std comes from a few warm-up episodes: a seed whose warm-up met only low goals
/// measured the height's std at 4.5 cm (seed 2027), which clipped every height above
/// 0.68 m to one value, so retract could not tell a high goal from a higher gripper and
/// drifted upward past it in 12 % of episodes. 10 cm keeps the whole workspace (table to
/// the highest goal, 0.45 m above it) inside the clip whatever the warm-up met.
pub(super) const POSITION_STD_FLOOR_M: f32 = 0.1;

/// Mean and std of each input dimension over `inputs` (std floored to stay invertible,
/// and to [`POSITION_STD_FLOOR_M`] for absolute positions).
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
    use sim_harness::layout::{DESIRED_GOAL, GRIP_POS, OBJECT_POS};
    let position = |i: usize| {
        [GRIP_POS, OBJECT_POS, DESIRED_GOAL]
            .iter()
            .any(|r| r.contains(&i))
    };
    let std = var
        .iter()
        .enumerate()
        .map(|(i, v)| {
            let floor = if position(i) {
                POSITION_STD_FLOOR_M
            } else {
                1e-4
            };
            (v.sqrt() as f32).max(floor)
        })
        .collect();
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
            cache.extend(self.model, self.head, data)?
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
        let inputs: Vec<Input> = grasp.iter().map(|(x, _)| *x).collect();
        let minibatch = model
            .features(&model::batch_tensor(&inputs).unwrap())
            .unwrap();
        let minibatch = minibatch.to_vec2::<f32>().unwrap();
        for (row, expected) in cached.iter().zip(&minibatch) {
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(
                bits(row),
                bits(expected),
                "a cached row differs from its minibatch row"
            );
        }
        // One new input at a time extends the cache with the bits of a whole batch, and
        // the old rows stay as they were.
        let first = cached.clone();
        let more = data(8);
        for n in 7..=8 {
            update(Head::Grasp, true)
                .run(&more[..n], &mut cache, &mut rng, &mut opt)
                .unwrap();
        }
        let grown = &cache.per_head[Head::Grasp.index()];
        assert_eq!(grown.len(), 8);
        assert_eq!(grown[..6], first[..]);
        let inputs: Vec<Input> = more.iter().map(|(x, _)| *x).collect();
        let whole = model
            .features(&model::batch_tensor(&inputs).unwrap())
            .unwrap();
        let whole = whole.to_vec2::<f32>().unwrap();
        for (row, expected) in grown.iter().zip(&whole) {
            assert_eq!(row.to_vec(), *expected);
        }
        // Too little data for a batch with minibatch bits: no cache.
        let mut small = FeatureCache::default();
        update(Head::Retract, true)
            .run(&data(2), &mut small, &mut rng, &mut opt)
            .unwrap();
        assert!(small.per_head.iter().all(Vec::is_empty));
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
