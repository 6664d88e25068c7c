//! The choreographer's targets and losses: generalised advantage estimation, the n-step
//! actor-critic loss of one segment (through the mixture actually sampled when exploration
//! is persistent), and the self-imitation loss over a stored success.

use candle_core::backprop::GradStore;
use candle_core::{D, Device, Tensor};
use policy_core::arch::Part;

use super::checkpoint::Success;
use super::config::A3cConfig;
use super::rollout::Trajectory;
use crate::model::{self, Model};
use crate::optim::clip_grad_norm;

/// Generalised advantage estimation over one finished episode (no bootstrap after the end).
/// Returns (advantages, returns = advantages + values).
pub fn gae(rewards: &[f64], values: &[f64], gamma: f64, lambda: f64) -> (Vec<f64>, Vec<f64>) {
    let n = rewards.len();
    let mut adv = vec![0.0; n];
    let mut running = 0.0;
    for t in (0..n).rev() {
        let next_value = if t + 1 < n { values[t + 1] } else { 0.0 };
        let delta = rewards[t] + gamma * next_value - values[t];
        running = delta + gamma * lambda * running;
        adv[t] = running;
    }
    let returns = adv.iter().zip(values).map(|(a, v)| a + v).collect();
    (adv, returns)
}

/// Discounted return from every step of an episode that ends after its last reward.
pub fn discounted_returns(rewards: &[f64], gamma: f64) -> Vec<f64> {
    let mut out = vec![0.0; rewards.len()];
    let mut running = 0.0;
    for (r, o) in rewards.iter().zip(&mut out).rev() {
        running = r + gamma * running;
        *o = running;
    }
    out
}

/// The LSTM over `features` (one row per decision) from state (h, c): the outputs, one
/// row per decision, and the final state.
fn lstm_sequence(
    model: &Model,
    features: &Tensor,
    h: &Tensor,
    c: &Tensor,
) -> candle_core::Result<(Tensor, Tensor, Tensor)> {
    let (mut h, mut c) = (h.clone(), c.clone());
    let n = features.dim(0)?;
    let mut hs = Vec::with_capacity(n);
    for t in 0..n {
        let (h2, c2) = model.lstm_step(&features.narrow(0, t, 1)?, &h, &c)?;
        hs.push(h2.clone());
        h = h2;
        c = c2;
    }
    Ok((Tensor::cat(&hs, 0)?, h, c))
}

/// The chosen behaviours' entries of `log_probs` (log-softmax rows, one per decision).
pub(super) fn chosen_log_probs(
    log_probs: &Tensor,
    choices: &[usize],
) -> candle_core::Result<Tensor> {
    let choices: Vec<u32> = choices.iter().map(|c| *c as u32).collect();
    let n = choices.len();
    let choices = Tensor::from_vec(choices, (n, 1), &Device::Cpu)?;
    log_probs.gather(&choices, 1)?.flatten_all()
}

/// Log-probabilities of the chosen behaviours under the persistent exploration policy
/// κ·[a = previous] + (1 − κ)·π(a|s), κ = `persistence`.
pub(super) fn persistent_log_probs(
    log_probs: &Tensor,
    choices: &[usize],
    repeats: &[bool],
    persistence: f64,
) -> candle_core::Result<Tensor> {
    let probs = chosen_log_probs(log_probs, choices)?.exp()?;
    let kept: Vec<f32> = repeats
        .iter()
        .map(|r| if *r { persistence as f32 } else { 0.0 })
        .collect();
    let kept = Tensor::from_vec(kept, repeats.len(), &Device::Cpu)?;
    kept.add(&(probs * (1.0 - persistence))?)?.log()
}

/// The gradients of `loss`, those of the arbiter clipped to a global norm of `grad_clip`.
fn arbiter_grads(model: &Model, loss: &Tensor, grad_clip: f64) -> candle_core::Result<GradStore> {
    let mut grads = loss.backward()?;
    clip_grad_norm(&mut grads, &model.part_vars(Part::Arbiter), grad_clip)?;
    Ok(grads)
}

/// One episode prepared for its segment updates: the frozen features of every decision
/// and, from one pass without gradients, the (normalised) advantages and the returns.
pub(super) struct Targets {
    features: Tensor,
    advantages: Vec<f64>,
    returns: Vec<f64>,
}

impl Targets {
    /// GAE over the whole episode from the critic's current values.
    ///
    /// # Errors
    /// A tensor error.
    pub fn new(
        model: &Model,
        config: &A3cConfig,
        traj: &Trajectory,
    ) -> candle_core::Result<Targets> {
        let n = traj.choices.len();
        let features = model
            .features(&model::batch_tensor(&traj.inputs)?)?
            .detach();
        let (h0, c0) = Model::zero_state()?;
        let (hs, _, _) = lstm_sequence(model, &features.narrow(0, 0, n)?, &h0, &c0)?;
        let (_, values) = model.actor_critic(&hs.detach())?;
        let values: Vec<f64> = values
            .flatten_all()?
            .to_vec1::<f32>()?
            .iter()
            .map(|v| f64::from(*v))
            .collect();
        let (mut adv, returns) = gae(&traj.rewards, &values, config.gamma, config.gae_lambda);
        if config.normalize_advantages {
            let mean = adv.iter().sum::<f64>() / n as f64;
            let std = (adv.iter().map(|a| (a - mean).powi(2)).sum::<f64>() / n as f64)
                .sqrt()
                .max(1e-6);
            adv.iter_mut().for_each(|a| *a = (*a - mean) / std);
        }
        Ok(Targets {
            features,
            advantages: adv,
            returns,
        })
    }
}

/// The loss of decisions `start..end` replayed from the (detached) LSTM state (h, c)
/// through the LSTM: policy gradient − entropy bonus + value regression (+ the expert's
/// guidance, [`A3cConfig::expert_guidance`]).
pub(super) struct SegmentStep {
    pub loss: f32,
    pub grads: GradStore,
    pub h: Tensor,
    pub c: Tensor,
}

/// One n-step actor-critic segment: its loss, clipped arbiter gradients and the LSTM state
/// to continue from (detached: truncated backpropagation through time).
pub(super) fn segment_step(
    model: &Model,
    config: &A3cConfig,
    traj: &Trajectory,
    targets: &Targets,
    (start, end): (usize, usize),
    h: &Tensor,
    c: &Tensor,
) -> candle_core::Result<SegmentStep> {
    let features = targets.features.narrow(0, start, end - start)?;
    let (hs, h_end, c_end) = lstm_sequence(model, &features, h, c)?;
    let (logits, values) = model.actor_critic(&hs)?;
    let values = values.flatten_all()?;
    let m = end - start;
    let to_tensor = |v: &[f64]| {
        Tensor::from_vec(
            v.iter().map(|x| *x as f32).collect::<Vec<_>>(),
            m,
            &Device::Cpu,
        )
    };
    let seg_adv = to_tensor(&targets.advantages[start..end])?;
    let seg_ret = to_tensor(&targets.returns[start..end])?;
    let log_probs = candle_nn::ops::log_softmax(&logits, D::Minus1)?;
    let chosen = if traj.persistence > 0.0 {
        persistent_log_probs(
            &log_probs,
            &traj.choices[start..end],
            &traj.repeats[start..end],
            traj.persistence,
        )?
    } else {
        chosen_log_probs(&log_probs, &traj.choices[start..end])?
    };
    let entropy = log_probs.exp()?.mul(&log_probs)?.sum(1)?.neg()?;
    let policy_loss = chosen.mul(&seg_adv)?.neg()?.mean_all()?;
    let value_loss = values.sub(&seg_ret)?.sqr()?.mean_all()?;
    let mut loss = policy_loss
        .add(&(value_loss * config.value_coef)?)?
        .sub(&(entropy.mean_all()? * config.entropy_coef)?)?;
    if config.expert_guidance > 0.0 {
        let labelled = chosen_log_probs(&log_probs, &traj.labels[start..end])?;
        loss = loss.sub(&(labelled.mean_all()? * config.expert_guidance)?)?;
    }
    Ok(SegmentStep {
        loss: loss.to_scalar::<f32>()?,
        grads: arbiter_grads(model, &loss, config.grad_clip)?,
        h: h_end.detach(),
        c: c_end.detach(),
    })
}

/// Self-imitation on a stored success: the LSTM replays the whole episode and the loss is
/// −log π(a|s)·(R − V)₊ + value_coef · ½ (R − V)₊², scaled by `self_imitation`, so only
/// choices that did better than the critic expected are reinforced. Returns the clipped
/// arbiter gradients.
pub(super) fn self_imitation_grads(
    model: &Model,
    config: &A3cConfig,
    stored: &Success,
) -> candle_core::Result<GradStore> {
    let features = model
        .features(&model::batch_tensor(&stored.inputs)?)?
        .detach();
    let (h0, c0) = Model::zero_state()?;
    let (hs, _, _) = lstm_sequence(model, &features, &h0, &c0)?;
    let (logits, values) = model.actor_critic(&hs)?;
    let returns: Vec<f32> = stored.returns.iter().map(|r| *r as f32).collect();
    let returns = Tensor::from_vec(returns, stored.returns.len(), &Device::Cpu)?;
    let gap = returns.sub(&values.flatten_all()?)?.relu()?;
    let log_probs = candle_nn::ops::log_softmax(&logits, D::Minus1)?;
    let policy_loss = chosen_log_probs(&log_probs, &stored.choices)?
        .mul(&gap.detach())?
        .neg()?
        .mean_all()?;
    let value_loss = (gap.sqr()?.mean_all()? * 0.5)?;
    let loss = (policy_loss.add(&(value_loss * config.value_coef)?)? * config.self_imitation)?;
    arbiter_grads(model, &loss, config.grad_clip)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn persistent_log_probs_mix_the_kept_choice_into_the_policy() {
        // π = softmax(0, ln 3, 0) = (0.2, 0.6, 0.2); κ = 0.5.
        let logits = Tensor::new(
            &[[0.0f32, 3f32.ln(), 0.0], [0.0, 3f32.ln(), 0.0]],
            &Device::Cpu,
        )
        .expect("logits");
        let log_probs = candle_nn::ops::log_softmax(&logits, D::Minus1).expect("log-softmax");
        let got = persistent_log_probs(&log_probs, &[1, 2], &[true, false], 0.5)
            .and_then(|t| t.to_vec1::<f32>())
            .expect("log probs");
        // Kept choice: 0.5 + 0.5·0.6 = 0.8; a fresh one: 0.5·0.2 = 0.1.
        assert!((got[0] - 0.8f32.ln()).abs() < 1e-6, "{got:?}");
        assert!((got[1] - 0.1f32.ln()).abs() < 1e-6, "{got:?}");
    }

    /// The arbiter's mean probability of `row` over `traj`'s decisions.
    fn mean_probability(model: &Model, traj: &Trajectory, row: usize) -> f32 {
        let features = model
            .features(&model::batch_tensor(&traj.inputs).expect("batch"))
            .expect("features");
        let (h0, c0) = Model::zero_state().expect("state");
        let (hs, _, _) = lstm_sequence(model, &features, &h0, &c0).expect("lstm");
        let (logits, _) = model.actor_critic(&hs).expect("actor");
        let probs = candle_nn::ops::softmax(&logits, D::Minus1).expect("softmax");
        let column = probs.narrow(1, row, 1).expect("row");
        column
            .mean_all()
            .and_then(|m| m.to_scalar::<f32>())
            .expect("mean")
    }

    #[test]
    fn the_expert_guidance_moves_the_arbiter_toward_the_labels() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let inputs: Vec<[f32; 28]> = (0..10)
            .map(|_| std::array::from_fn(|_| rng.random_range(-1.0f32..1.0)))
            .collect();
        // Choices the labels disagree with, and no reward: what the actor-critic terms
        // do to the labels' probability (no entropy bonus, no critic weight) is noise.
        let traj = Trajectory {
            persistence: 0.0,
            admissible: 0,
            greedy: 0,
            inputs,
            choices: vec![0; 10],
            labels: vec![2; 10],
            repeats: vec![false; 10],
            rewards: vec![0.0; 10],
            success: false,
        };
        let train = |guidance: f64| {
            let mut init = rand_chacha::ChaCha8Rng::seed_from_u64(3);
            let model = Model::new(&mut init, &[0.0; 28], &[1.0; 28]).expect("model");
            let config = A3cConfig {
                entropy_coef: 0.0,
                value_coef: 0.0,
                expert_guidance: guidance,
                segment: 10,
                ..A3cConfig::default()
            };
            let before = mean_probability(&model, &traj, 2);
            let params = candle_nn::ParamsAdamW {
                lr: 1e-2,
                ..Default::default()
            };
            let mut adam =
                crate::optim::ResumableAdamW::new(model.part_vars(Part::Arbiter), params)
                    .expect("optimiser");
            for _ in 0..30 {
                let targets = Targets::new(&model, &config, &traj).expect("targets");
                let (h, c) = Model::zero_state().expect("state");
                let step =
                    segment_step(&model, &config, &traj, &targets, (0, 10), &h, &c).expect("step");
                adam.step(&step.grads).expect("update");
            }
            (before, mean_probability(&model, &traj, 2))
        };
        let (before, guided) = train(1.0);
        let (same_start, unguided) = train(0.0);
        assert_eq!(before, same_start);
        assert!(
            guided > 0.7 && unguided < before,
            "label probability {before}: guided {guided}, unguided {unguided}"
        );
    }

    #[test]
    fn discounted_returns_match_hand_computed_example() {
        // γ = 0.5: G2 = 2; G1 = 0 + 0.5·2 = 1; G0 = 1 + 0.5·1 = 1.5.
        assert_eq!(
            discounted_returns(&[1.0, 0.0, 2.0], 0.5),
            vec![1.5, 1.0, 2.0]
        );
        assert!(discounted_returns(&[], 0.9).is_empty());
    }

    #[test]
    fn gae_matches_hand_computed_example() {
        // Three steps, γ = 0.9, λ = 0.8.
        let rewards = [1.0, 0.0, 2.0];
        let values = [0.5, 0.4, 0.3];
        let (adv, ret) = gae(&rewards, &values, 0.9, 0.8);
        // δ2 = 2 − 0.3 = 1.7; δ1 = 0 + 0.9·0.3 − 0.4 = −0.13; δ0 = 1 + 0.9·0.4 − 0.5 = 0.86.
        // A2 = 1.7; A1 = −0.13 + 0.72·1.7 = 1.094; A0 = 0.86 + 0.72·1.094 = 1.64768.
        let expected = [1.64768, 1.094, 1.7];
        for (a, e) in adv.iter().zip(expected) {
            assert!((a - e).abs() < 1e-12, "{adv:?}");
        }
        for ((r, a), v) in ret.iter().zip(&adv).zip(values) {
            assert!((r - (a + v)).abs() < 1e-12);
        }
    }
}
