//! An independent implementation of the network: f64, straight from the safetensors file
//! and JSON metadata, written from the architecture description (not from policy-core's
//! code). It stands in for the trainer's PyTorch-equivalent model.

use std::collections::HashMap;

use safetensors::SafeTensors;

pub struct Reference {
    t: HashMap<String, (Vec<usize>, Vec<f64>)>,
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
    pub clip: f64,
}

pub struct HeadRef {
    pub mean: Vec<f64>,
    pub log_std: Vec<f64>,
    pub action: Vec<f64>,
}

pub struct LstmRef {
    pub h: Vec<f64>,
    pub c: Vec<f64>,
    pub logits: Vec<f64>,
    pub probabilities: Vec<f64>,
    pub value: f64,
}

impl Reference {
    pub fn load(stem: &str) -> Reference {
        let bytes = super::read(&format!("{stem}.safetensors"));
        let meta: serde_json::Value =
            serde_json::from_slice(&super::read(&format!("{stem}.json"))).unwrap();
        let st = SafeTensors::deserialize(&bytes).unwrap();
        let mut t = HashMap::new();
        for (name, view) in st.tensors() {
            assert_eq!(view.dtype(), safetensors::Dtype::F32);
            let v: Vec<f64> = view
                .data()
                .chunks(4)
                .map(|c| f32::from_le_bytes(c.try_into().unwrap()) as f64)
                .collect();
            t.insert(name, (view.shape().to_vec(), v));
        }
        let mean = t["normalizer.mean"].1.clone();
        let std = t["normalizer.std"].1.clone();
        let clip = meta["normalizer_clip"].as_f64().unwrap();
        Reference { t, mean, std, clip }
    }

    /// PyTorch `nn.Linear`: `y = x Wᵀ + b` with `W` stored `[out, in]`.
    fn linear(&self, prefix: &str, weight: &str, bias: &str, x: &[f64]) -> Vec<f64> {
        let (shape, w) = &self.t[&format!("{prefix}{weight}")];
        let (_, b) = &self.t[&format!("{prefix}{bias}")];
        assert_eq!(shape[1], x.len());
        (0..shape[0])
            .map(|o| {
                b[o] + (0..shape[1])
                    .map(|i| w[o * shape[1] + i] * x[i])
                    .sum::<f64>()
            })
            .collect()
    }

    pub fn features(&self, obs: &[f32; 28]) -> Vec<f64> {
        let elu = |v: f64| if v > 0.0 { v } else { v.exp_m1() };
        let n: Vec<f64> = (0..28)
            .map(|i| ((obs[i] as f64 - self.mean[i]) / self.std[i]).clamp(-self.clip, self.clip))
            .collect();
        let f1: Vec<f64> = self
            .linear("features.0.", "weight", "bias", &n)
            .into_iter()
            .map(elu)
            .collect();
        self.linear("features.2.", "weight", "bias", &f1)
            .into_iter()
            .map(elu)
            .collect()
    }

    pub fn head(&self, head: &str, f: &[f64], noise: Option<&[f32; 5]>) -> HeadRef {
        let mean = self.linear(&format!("heads.{head}.mean."), "weight", "bias", f);
        let log_std: Vec<f64> = self
            .linear(&format!("heads.{head}.log_std."), "weight", "bias", f)
            .into_iter()
            .map(|v| v.clamp(-5.0, 2.0))
            .collect();
        let action = (0..5)
            .map(|k| match noise {
                None => mean[k].tanh(),
                Some(e) => (mean[k] + log_std[k].exp() * e[k] as f64).tanh(),
            })
            .collect();
        HeadRef {
            mean,
            log_std,
            action,
        }
    }

    /// `nn.LSTMCell` (gates i, f, g, o) then actor and critic on the new `h`.
    pub fn lstm(&self, f: &[f64], h: &[f64], c: &[f64]) -> LstmRef {
        let gi = self.linear("arbiter.lstm.", "weight_ih", "bias_ih", f);
        let gh = self.linear("arbiter.lstm.", "weight_hh", "bias_hh", h);
        let g: Vec<f64> = gi.iter().zip(&gh).map(|(a, b)| a + b).collect();
        let sig = |v: f64| 1.0 / (1.0 + (-v).exp());
        let n = h.len();
        let mut h2 = vec![0.0; n];
        let mut c2 = vec![0.0; n];
        for k in 0..n {
            let (i, fg, gg, o) = (
                sig(g[k]),
                sig(g[n + k]),
                g[2 * n + k].tanh(),
                sig(g[3 * n + k]),
            );
            c2[k] = fg * c[k] + i * gg;
            h2[k] = o * c2[k].tanh();
        }
        let logits = self.linear("arbiter.actor.", "weight", "bias", &h2);
        let value = self.linear("arbiter.critic.", "weight", "bias", &h2)[0];
        let m = logits.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let e: Vec<f64> = logits.iter().map(|l| (l - m).exp()).collect();
        let s: f64 = e.iter().sum();
        LstmRef {
            h: h2,
            c: c2,
            probabilities: e.iter().map(|v| v / s).collect(),
            logits,
            value,
        }
    }
}
