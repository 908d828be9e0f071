//! The non-equivariant baselines: CNN SAC (docs/REFERENCE.md §1.7) and the FERM networks (§1.8).

use tch::Tensor;
use tch::nn::{self, Module};

use crate::error::Result;
use crate::models::{ACTION_DIM, SacActor, SacCritic, check_action, check_obs, clamp_log_std};

/// A 3×3 Conv2d (our own struct so the FERM actor can share the critic's tensors).
#[derive(Debug)]
struct Conv {
    ws: Tensor,
    bs: Tensor,
    padding: i64,
}

impl Conv {
    /// The reference's init: Xavier-normal weights, PyTorch's default bias.
    fn new(p: &nn::Path, c_in: i64, c_out: i64, padding: i64) -> Conv {
        let (fan_in, fan_out) = ((c_in * 9) as f64, (c_out * 9) as f64);
        let bound = 1.0 / fan_in.sqrt();
        let ws = p.var(
            "weight",
            &[c_out, c_in, 3, 3],
            nn::Init::Randn {
                mean: 0.0,
                stdev: (2.0 / (fan_in + fan_out)).sqrt(),
            },
        );
        let bs = p.var(
            "bias",
            &[c_out],
            nn::Init::Uniform {
                lo: -bound,
                up: bound,
            },
        );
        Conv { ws, bs, padding }
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let p = self.padding;
        Ok(x.f_conv2d(&self.ws, Some(&self.bs), [1, 1], [p, p], [1, 1], 1)?)
    }
}

/// Linear with Xavier-uniform weights (gain 1) and zero bias.
fn linear(p: &nn::Path, n_in: i64, n_out: i64) -> nn::Linear {
    let bound = (6.0 / (n_in + n_out) as f64).sqrt();
    let cfg = nn::LinearConfig {
        ws_init: nn::Init::Uniform {
            lo: -bound,
            up: bound,
        },
        bs_init: Some(nn::Init::Const(0.0)),
        bias: true,
    };
    nn::linear(p, n_in, n_out, cfg)
}

/// The `SACEncoder` conv stack; the last conv outputs `last` channels at 1×1.
#[derive(Debug)]
struct ConvStack {
    convs: Vec<Conv>,
}

impl ConvStack {
    fn new(p: &nn::Path, last: i64) -> ConvStack {
        let spec = [
            (2, 16, 1),
            (16, 32, 1),
            (32, 64, 1),
            (64, 128, 1),
            (128, 256, 1),
            (256, 256, 0),
            (256, last, 0),
        ];
        let convs = spec
            .iter()
            .enumerate()
            .map(|(i, &(ci, co, pad))| Conv::new(&(p / format!("conv{}", i + 1)), ci, co, pad))
            .collect();
        ConvStack { convs }
    }

    /// `[batch, 2, 128, 128]` → `[batch, last]`.
    fn forward(&self, obs: &Tensor) -> Result<Tensor> {
        check_obs("CNN encoder", obs)?;
        let mut x = obs.shallow_clone();
        for (i, c) in self.convs.iter().enumerate() {
            x = c.forward(&x)?;
            // Pools after conv1–4 (128 → 8) and after conv6 (6 → 3), before the ReLU: the two
            // commute, and the ReLU then sees a quarter of the values.
            if i < 4 || i == 5 {
                x = x.f_max_pool2d([2, 2], [2, 2], [0, 0], [1, 1], false)?;
            }
            x = x.f_relu()?;
        }
        Ok(x.f_flatten(1, 3)?)
    }
}

/// CNN SAC actor: the 128-d encoder, `Linear(128, 5)` for the mean and for the log-std.
#[derive(Debug)]
pub struct CnnActor {
    encoder: ConvStack,
    mean: nn::Linear,
    log_std: nn::Linear,
}

impl CnnActor {
    pub fn new(p: &nn::Path) -> Result<CnnActor> {
        Ok(CnnActor {
            encoder: ConvStack::new(&(p / "enc"), 128),
            mean: linear(&(p / "mean"), 128, ACTION_DIM),
            log_std: linear(&(p / "log_std"), 128, ACTION_DIM),
        })
    }
}

impl SacActor for CnnActor {
    fn forward(&self, obs: &Tensor) -> Result<(Tensor, Tensor)> {
        let h = self.encoder.forward(obs)?;
        Ok((
            self.mean.forward(&h),
            clamp_log_std(&self.log_std.forward(&h))?,
        ))
    }
}

/// cat(feature, action) → Linear → ReLU → Linear(·, 1).
#[derive(Debug)]
struct Mlp {
    layers: Vec<nn::Linear>,
}

impl Mlp {
    fn new(p: &nn::Path, sizes: &[i64]) -> Mlp {
        let layers = sizes
            .windows(2)
            .enumerate()
            .map(|(i, w)| linear(&(p / format!("fc{}", i + 1)), w[0], w[1]))
            .collect();
        Mlp { layers }
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut x = x.shallow_clone();
        for (i, l) in self.layers.iter().enumerate() {
            x = l.forward(&x);
            if i + 1 < self.layers.len() {
                x = x.f_relu()?;
            }
        }
        Ok(x)
    }
}

/// CNN SAC critic: one 128-d encoder shared by two heads cat(h, a) → 128 → ReLU → 1.
#[derive(Debug)]
pub struct CnnCritic {
    encoder: ConvStack,
    q1: Mlp,
    q2: Mlp,
}

impl CnnCritic {
    pub fn new(p: &nn::Path) -> Result<CnnCritic> {
        let sizes = [128 + ACTION_DIM, 128, 1];
        Ok(CnnCritic {
            encoder: ConvStack::new(&(p / "enc"), 128),
            q1: Mlp::new(&(p / "q1"), &sizes),
            q2: Mlp::new(&(p / "q2"), &sizes),
        })
    }
}

impl SacCritic for CnnCritic {
    fn encode(&self, obs: &Tensor) -> Result<Tensor> {
        self.encoder.forward(obs)
    }

    fn q(&self, h: &Tensor, action: &Tensor) -> Result<(Tensor, Tensor)> {
        check_action("CnnCritic", action)?;
        mlp_heads(&self.q1, &self.q2, h, action)
    }
}

/// The twin MLP heads on `[features, action]`.
fn mlp_heads(q1: &Mlp, q2: &Mlp, h: &Tensor, action: &Tensor) -> Result<(Tensor, Tensor)> {
    let x = Tensor::f_cat(&[h.shallow_clone(), action.to_kind(h.kind())], 1)?;
    Ok((q1.forward(&x)?, q2.forward(&x)?))
}

/// FERM feature dimension.
pub const FERM_FEATURE: i64 = 50;

/// `CURLSACEncoder`: the conv stack ending in 1024 channels, `Linear(1024, 50)`, LayerNorm(50).
#[derive(Debug)]
pub struct FermEncoder {
    convs: ConvStack,
    fc: nn::Linear,
    norm: nn::LayerNorm,
}

impl FermEncoder {
    pub fn new(p: &nn::Path) -> FermEncoder {
        FermEncoder {
            convs: ConvStack::new(&(p / "convs"), 1024),
            fc: linear(&(p / "fc"), 1024, FERM_FEATURE),
            norm: nn::layer_norm(p / "ln", vec![FERM_FEATURE], Default::default()),
        }
    }

    /// `[batch, 50]`. With `detach_convs`, no gradient reaches the conv layers (the fc and
    /// LayerNorm still get theirs), as in FERM's actor loss.
    pub fn forward(&self, obs: &Tensor, detach_convs: bool) -> Result<Tensor> {
        let h = self.convs.forward(obs)?;
        let h = if detach_convs { h.detach() } else { h };
        Ok(self.norm.forward(&self.fc.forward(&h)))
    }
}

/// FERM actor: its encoder, then separate 50→1024→1024→5 MLPs for the mean and the log-std.
/// As in the reference, its convs are the critic's and the actor's loss does not train them:
/// no gradient reaches them here, and the learner copies the critic's in
/// (`learner::sac::Sac::tie_actor_convs`), so that the actor's own variables, which the
/// workers load, hold them. Its fc and LayerNorm are its own.
#[derive(Debug)]
pub struct FermActor {
    encoder: FermEncoder,
    mean: Mlp,
    log_std: Mlp,
}

impl FermActor {
    pub fn new(p: &nn::Path) -> Result<FermActor> {
        let sizes = [FERM_FEATURE, 1024, 1024, ACTION_DIM];
        Ok(FermActor {
            encoder: FermEncoder::new(&(p / "enc")),
            mean: Mlp::new(&(p / "mean"), &sizes),
            log_std: Mlp::new(&(p / "log_std"), &sizes),
        })
    }
}

impl SacActor for FermActor {
    fn forward(&self, obs: &Tensor) -> Result<(Tensor, Tensor)> {
        let h = self.encoder.forward(obs, true)?;
        Ok((
            self.mean.forward(&h)?,
            clamp_log_std(&self.log_std.forward(&h)?)?,
        ))
    }
}

/// FERM critic: one encoder, twin (50 + 5)→1024→1024→1 MLPs.
#[derive(Debug)]
pub struct FermCritic {
    encoder: FermEncoder,
    q1: Mlp,
    q2: Mlp,
}

impl FermCritic {
    pub fn new(p: &nn::Path) -> Result<FermCritic> {
        let sizes = [FERM_FEATURE + ACTION_DIM, 1024, 1024, 1];
        Ok(FermCritic {
            encoder: FermEncoder::new(&(p / "enc")),
            q1: Mlp::new(&(p / "q1"), &sizes),
            q2: Mlp::new(&(p / "q2"), &sizes),
        })
    }
}

impl SacCritic for FermCritic {
    fn encode(&self, obs: &Tensor) -> Result<Tensor> {
        self.encoder.forward(obs, false)
    }

    fn q(&self, h: &Tensor, action: &Tensor) -> Result<(Tensor, Tensor)> {
        check_action("FermCritic", action)?;
        mlp_heads(&self.q1, &self.q2, h, action)
    }
}
