//! The learnable operator M of the Internal Model Control scheme, and its parameters.
//!
//! With ŵ the disturbance reconstructed by the controller's internal model (see
//! [`crate::core::rollout`]) and r the reference, the offset added to the base controller's
//! reference is
//!   rPB:  δ = a · M1(ŵ) ⊙ M2([ŵ, r])    (M1 a contractive REN, M2 a bounded MLP),
//!   bPB:  δ = a · M1(ŵ)                 (the original Performance Boosting: no reference),
//!   base: δ = 0                          (the base controller alone).
//! M1(ŵ) ∈ ℓp for ŵ ∈ ℓp and M2 is bounded, so δ ∈ ℓp and tracking is kept for *any*
//! parameter values (Theorem 1 and Remark 1 of the paper).
//!
//! **Reference-aware M1** ([`M1Inputs`]): M1 may also receive the reference's changes,
//! M1([ŵₜ, Δrₜ]) with Δrₜ = rₜ − rₜ₋₁ and r₋₁ = 0 (so Δr₀ = r₀, and a waypoint reference gives
//! an impulse at every switch). Δr is in ℓp for a reference that changes finitely often —
//! every reference rpb draws holds its last value after a finite sequence — so M1's input,
//! hence M1's output and δ, stay in ℓp, and Theorem 1 holds for any parameters as before.
//! Δr is exogenous data: nothing learnable lies upstream of it, and the backward pass drops
//! its cotangent. M2's input is unchanged. What this costs: M1(0, Δr) ≠ 0, so M no longer
//! maps the reconstruction of a trajectory that tracks the reference exactly to 0, which
//! Theorem 2's proof needs (`rpb certify` says so).
//!
//! **M2 that sees the robots** ([`M2Inputs`]): M2 may also receive the robots' relative
//! positions pᵢ − pⱼ (i < j, from the measured state xₜ), M2([ŵₜ, rₜ, (pᵢ − pⱼ)ₜ]). M2's output
//! is bounded for any input (|yᵢ| ≤ Σⱼ|W_L,ij| + |b_L,i|), so δ = a·M1 ⊙ M2 stays in ℓp and
//! Theorem 1 holds for any parameters as before; but δ is then a feedback of the state
//! through M2 (the backward pass carries M2's input cotangent into xₜ), M is no longer an
//! operator of ŵ alone (no α(M), no Theorem 2), and M2's evaluations are not shared between
//! steps (its input moves with the robots).
//!
//! [`Controller`] holds the parameters (what checkpoints store and Adam updates, through a
//! flat vector in a fixed order: REN X, Y, B2, C2, D21, D22, D12, then MLP weight/bias per
//! layer). [`CompiledController`] is derived from it once per parameter update and runs one
//! step forward, or one step's vector–Jacobian product ([`compiled`]).

pub mod compiled;

pub use compiled::{CompiledController, ControllerTape, ControllerWork};

use crate::core::linalg::Matrix;
use crate::core::mlp::{Activation, Mlp};
use crate::core::ren::{
    CompiledRen, ContractiveRen, ImplicitGrads, LipschitzRen, OutputConvention, RenDims, RenGrads,
};
use crate::core::rng::Rng;
use serde::{Deserialize, Serialize};

/// Which controller runs: rPB (the paper's method), bPB (the baseline) or the base
/// controller alone.
///
/// # Example
///
/// ```
/// use rpb::prelude::*;
///
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// # let text = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/quick.toml"));
/// # let exp = Experiment::from_str(text, "quick.toml", "quick")?;
/// for variant in [Variant::Rpb, Variant::Bpb, Variant::Base] {
///     let spec = ControllerSpec::paper(variant);
///     let c = Controller::random(&spec, exp.state_dim(), exp.reference_dim(), &mut Rng::seed_from_u64(1));
///     assert_eq!(c.num_params() == 0, variant == Variant::Base); // the base controller: δ = 0
/// }
/// # Ok(())
/// # }
/// ```
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Hash)]
#[serde(rename_all = "snake_case")]
pub enum Variant {
    /// δ = a · REN(ŵ) ⊙ MLP([ŵ, r]) — the paper's method.
    Rpb,
    /// δ = a · REN(ŵ) — the original Performance Boosting (baseline).
    Bpb,
    /// δ = 0 — the base controller alone.
    Base,
}

impl Variant {
    pub fn name(self) -> &'static str {
        match self {
            Variant::Rpb => "rpb",
            Variant::Bpb => "bpb",
            Variant::Base => "base",
        }
    }
}

impl std::fmt::Display for Variant {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Architecture and initialisation of a controller (what a config describes).
///
/// # Example
///
/// ```
/// use rpb::prelude::*;
///
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// # let text = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/quick.toml"));
/// # let exp = Experiment::from_str(text, "quick.toml", "quick")?;
/// // The paper's sizes, with a larger REN.
/// let spec = ControllerSpec { ren_state: 12, ..ControllerSpec::paper(Variant::Rpb) };
/// let c = Controller::random(&spec, exp.state_dim(), exp.reference_dim(), &mut Rng::seed_from_u64(1));
/// assert!(c.num_params() > Controller::random(
///     &ControllerSpec::paper(Variant::Rpb), exp.state_dim(), exp.reference_dim(), &mut Rng::seed_from_u64(1),
/// ).num_params());
/// # Ok(())
/// # }
/// ```
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ControllerSpec {
    pub variant: Variant,
    /// Parametrization of M1.
    pub m1: M1Kind,
    /// γ of a Lipschitz M1 (its certified incremental ℓ2 gain).
    pub gamma: f64,
    /// REN internal state n.
    pub ren_state: usize,
    /// REN equilibrium layer width l.
    pub ren_nl: usize,
    pub posdef_tol: f64,
    pub contraction_rate_lb: f64,
    pub output_convention: OutputConvention,
    /// Hidden widths of the MLP (its input is [ŵ, r], its output has the reference's size).
    pub mlp_hidden: Vec<usize>,
    pub mlp_activation: Activation,
    pub amplification: f64,
    /// Standard deviation of the initial REN parameters.
    pub ren_init_std: f64,
    /// Standard deviation of the initial MLP parameters.
    pub mlp_init_std: f64,
    /// Saturation bound of M1's output (see [`Controller::m1_bound`]).
    pub m1_bound: Option<f64>,
    /// Lipschitz constant of M2 by construction (see [`Mlp::lipschitz`]).
    pub m2_lipschitz: Option<f64>,
    /// What M1 receives (ŵ, or [ŵ, Δr]).
    pub m1_inputs: M1Inputs,
    /// What M2 receives ([ŵ, r], or [ŵ, r, relative positions]).
    pub m2_inputs: M2Inputs,
    /// How M2's parameters are drawn.
    pub mlp_init: MlpInit,
}

impl ControllerSpec {
    /// The paper code's architecture: REN n = l = 8, MLP hidden 15, 20, 14 (sigmoid),
    /// amplification 20, initial std 0.1.
    pub fn paper(variant: Variant) -> Self {
        Self {
            variant,
            m1: M1Kind::Contractive,
            gamma: 1.0,
            ren_state: 8,
            ren_nl: 8,
            posdef_tol: 1e-3,
            contraction_rate_lb: 1.0,
            output_convention: OutputConvention::UpdatedState,
            mlp_hidden: vec![15, 20, 14],
            mlp_activation: Activation::Sigmoid,
            amplification: 20.0,
            ren_init_std: 0.1,
            mlp_init_std: 0.1,
            m1_bound: None,
            m2_lipschitz: None,
            m1_inputs: M1Inputs::default(),
            m2_inputs: M2Inputs::default(),
            mlp_init: MlpInit::Normal,
        }
    }
}

/// Which REN parametrization M1 uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum M1Kind {
    /// Contractive REN: ℓp-stable for any parameters (the paper's choice).
    #[default]
    Contractive,
    /// Lipschitz (γ-) REN: incremental ℓ2 gain ≤ γ for any parameters (what Theorem 2 needs).
    Lipschitz,
}

/// What M1 receives: ŵ alone (the paper), or [ŵ, Δr] with Δrₜ = rₜ − rₜ₋₁, r₋₁ = 0 (see the
/// module documentation). Written in configs and checkpoints as the list of input names,
/// `["w_hat"]` or `["w_hat", "reference_change"]` ([`M1Inputs::NAMES`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct M1Inputs {
    /// Whether M1 also receives the reference's change Δr.
    pub reference_change: bool,
}

impl M1Inputs {
    /// The name of ŵ as an M1 input.
    pub(crate) const W_HAT: &'static str = "w_hat";
    /// The name of Δr as an M1 input.
    pub(crate) const REFERENCE_CHANGE: &'static str = "reference_change";
    /// The lists of inputs M1 can have, as written in a config.
    pub(crate) const NAMES: [&'static [&'static str]; 2] =
        [&[Self::W_HAT], &[Self::W_HAT, Self::REFERENCE_CHANGE]];

    /// M1 sees ŵ and Δr.
    pub const WITH_REFERENCE_CHANGE: M1Inputs = M1Inputs {
        reference_change: true,
    };

    /// The input names, in the order M1 receives them.
    pub fn names(self) -> &'static [&'static str] {
        Self::NAMES[usize::from(self.reference_change)]
    }

    /// The inputs from their names (exactly one of [`Self::NAMES`]).
    pub(crate) fn from_names<S: AsRef<str>>(names: &[S]) -> Result<Self, String> {
        let given: Vec<&str> = names.iter().map(AsRef::as_ref).collect();
        match Self::NAMES.iter().position(|n| *n == given.as_slice()) {
            Some(i) => Ok(Self {
                reference_change: i == 1,
            }),
            None => Err(format!(
                "M1's inputs {given:?} are not one of {:?} or {:?}",
                Self::NAMES[0],
                Self::NAMES[1]
            )),
        }
    }

    /// ŵ alone (the paper's M1, the default).
    pub(crate) fn is_w_hat_only(&self) -> bool {
        !self.reference_change
    }

    /// The length of M1's input for a plant with `state_dim` states and `reference_dim`
    /// reference components.
    pub fn input_dim(self, state_dim: usize, reference_dim: usize) -> usize {
        state_dim
            + if self.reference_change {
                reference_dim
            } else {
                0
            }
    }
}

impl Serialize for M1Inputs {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        self.names().serialize(s)
    }
}

impl<'de> Deserialize<'de> for M1Inputs {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let names = Vec::<String>::deserialize(d)?;
        Self::from_names(&names).map_err(serde::de::Error::custom)
    }
}

/// What M2 receives: [ŵ, r] (the paper), or [ŵ, r, (pᵢ − pⱼ)_{i<j}] with the planar agents'
/// relative positions from the tracked outputs y = h(x) (see the module documentation).
/// Written as the list of names, `["w_hat", "reference"]` or `["w_hat", "reference",
/// "relative_positions"]` ([`M2Inputs::NAMES`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct M2Inputs {
    /// Whether M2 also receives the agents' relative positions.
    pub relative_positions: bool,
}

impl M2Inputs {
    /// The lists of inputs M2 can have, as written in a config.
    pub(crate) const NAMES: [&'static [&'static str]; 2] = [
        &["w_hat", "reference"],
        &["w_hat", "reference", "relative_positions"],
    ];

    /// M2 sees the relative positions too.
    pub const WITH_RELATIVE_POSITIONS: M2Inputs = M2Inputs {
        relative_positions: true,
    };

    /// The input names, in the order M2 receives them.
    pub fn names(self) -> &'static [&'static str] {
        Self::NAMES[usize::from(self.relative_positions)]
    }

    /// The inputs from their names (exactly one of [`Self::NAMES`]).
    pub(crate) fn from_names<S: AsRef<str>>(names: &[S]) -> Result<Self, String> {
        let given: Vec<&str> = names.iter().map(AsRef::as_ref).collect();
        match Self::NAMES.iter().position(|n| *n == given.as_slice()) {
            Some(i) => Ok(Self {
                relative_positions: i == 1,
            }),
            None => Err(format!(
                "M2's inputs {given:?} are not one of {:?} or {:?}",
                Self::NAMES[0],
                Self::NAMES[1]
            )),
        }
    }

    /// [ŵ, r] (the paper's M2, the default).
    pub(crate) fn is_paper(&self) -> bool {
        !self.relative_positions
    }

    /// How many inputs M2 receives after [ŵ, r] for a reference (and output) of
    /// `reference_dim` components: N(N − 1) relative coordinates of N = `reference_dim`/2
    /// planar agents.
    pub(crate) fn extra_len(self, reference_dim: usize) -> usize {
        let agents = reference_dim / 2;
        if self.relative_positions {
            agents * agents.saturating_sub(1)
        } else {
            0
        }
    }
}

impl Serialize for M2Inputs {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        self.names().serialize(s)
    }
}

impl<'de> Deserialize<'de> for M2Inputs {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let names = Vec::<String>::deserialize(d)?;
        Self::from_names(&names).map_err(serde::de::Error::custom)
    }
}

/// How M2's (the MLP's) parameters are drawn.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum MlpInit {
    /// Every weight and bias from N(0, `mlp_init_std`²) (rpb's default).
    #[default]
    Normal,
    /// PyTorch's default `nn.Linear` initialisation: weights and biases of a layer with
    /// `fan_in` inputs uniform in [−1/√fan_in, 1/√fan_in].
    Pytorch,
}

/// The operator M1: a REN in one of two direct parametrizations. Both share the explicit
/// model, its time stepping and its VJP; only the free parameters differ.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum M1 {
    Contractive(ContractiveRen),
    Lipschitz(LipschitzRen),
}

impl M1 {
    pub fn dims(&self) -> RenDims {
        match self {
            M1::Contractive(r) => r.dims,
            M1::Lipschitz(r) => r.dims,
        }
    }

    pub fn kind(&self) -> M1Kind {
        match self {
            M1::Contractive(_) => M1Kind::Contractive,
            M1::Lipschitz(_) => M1Kind::Lipschitz,
        }
    }

    pub fn compile(&self) -> CompiledRen {
        match self {
            M1::Contractive(r) => r.compile(),
            M1::Lipschitz(r) => r.compile(),
        }
    }

    pub fn num_params(&self) -> usize {
        match self {
            M1::Contractive(r) => r.num_params(),
            M1::Lipschitz(r) => r.num_params(),
        }
    }

    /// The free-parameter tensors with their names, in the flattening order.
    pub fn tensors(&self) -> Vec<(&'static str, &Matrix)> {
        match self {
            M1::Contractive(r) => r.params.tensors().to_vec(),
            M1::Lipschitz(r) => r.params.tensors(),
        }
    }

    pub fn tensors_mut(&mut self) -> Vec<&mut Matrix> {
        match self {
            M1::Contractive(r) => r.params.tensors_mut().into_iter().collect(),
            M1::Lipschitz(r) => r.params.tensors_mut(),
        }
    }

    pub fn check_shapes(&self) -> Result<(), String> {
        match self {
            M1::Contractive(r) => r.params.check_shapes(r.dims),
            M1::Lipschitz(r) => r.params.check_shapes(r.dims),
        }
    }

    /// Gradients of the implicit matrices pulled back to the free parameters, flattened in
    /// the order of [`Self::tensors`].
    pub(crate) fn param_grads_flat(&self, ig: &ImplicitGrads) -> Vec<f64> {
        let mut v = Vec::with_capacity(self.num_params());
        match self {
            M1::Contractive(r) => r
                .param_grads(ig)
                .tensors()
                .iter()
                .for_each(|(_, t)| v.extend_from_slice(t.as_slice())),
            M1::Lipschitz(r) => r
                .param_grads(ig)
                .tensors()
                .iter()
                .for_each(|(_, t)| v.extend_from_slice(t.as_slice())),
        }
        v
    }
}

/// The operator M with its parameters.
///
/// # Example
///
/// ```
/// use rpb::prelude::*;
///
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// # let text = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/quick.toml"));
/// # let exp = Experiment::from_str(text, "quick.toml", "quick")?;
/// let mut c = Controller::random(&exp.controller, exp.state_dim(), exp.reference_dim(), &mut Rng::seed_from_u64(7));
/// // Its parameters as one flat vector (the order of the gradient of ClosedLoop::batch_gradient).
/// let mut flat = c.flat_params();
/// assert_eq!(flat.len(), c.num_params());
/// flat[0] += 1e-3;
/// c.set_flat_params(&flat);
/// assert_eq!(c.flat_params(), flat);
/// # Ok(())
/// # }
/// ```
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Controller {
    pub variant: Variant,
    /// a in δ = a · M1 ⊙ M2 (20 in the paper's code).
    pub amplification: f64,
    /// M1 (present for rPB and bPB).
    pub ren: Option<M1>,
    /// M2 (present for rPB).
    pub mlp: Option<Mlp>,
    /// Optional bound A on M1's output, by construction: M1 ↦ A·tanh(M1/A) (1-Lipschitz, so
    /// M1's gain is kept, and |·| ≤ |M1| so δ stays in ℓp). Needed for a certified gain of
    /// the product M1 ⊙ M2.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub m1_bound: Option<f64>,
    /// What M1 receives; absent in a checkpoint: ŵ alone (every checkpoint before it existed).
    #[serde(default, skip_serializing_if = "M1Inputs::is_w_hat_only")]
    pub m1_inputs: M1Inputs,
    /// What M2 receives; absent in a checkpoint: [ŵ, r] (every checkpoint before it existed).
    #[serde(default, skip_serializing_if = "M2Inputs::is_paper")]
    pub m2_inputs: M2Inputs,
}

impl Controller {
    pub fn base() -> Self {
        Self {
            variant: Variant::Base,
            amplification: 0.0,
            ren: None,
            mlp: None,
            m1_bound: None,
            m1_inputs: M1Inputs::default(),
            m2_inputs: M2Inputs::default(),
        }
    }

    /// A controller with randomly initialised parameters for a plant with state dimension
    /// `state_dim` (the REN's input ŵ, with Δr after it for a reference-aware M1) and
    /// reference dimension `reference_dim` (δ).
    pub fn random(
        spec: &ControllerSpec,
        state_dim: usize,
        reference_dim: usize,
        rng: &mut Rng,
    ) -> Self {
        if spec.variant == Variant::Base {
            return Self::base();
        }
        let dims = RenDims {
            input: spec.m1_inputs.input_dim(state_dim, reference_dim),
            output: reference_dim,
            state: spec.ren_state,
            nl: spec.ren_nl,
        };
        let ren = match spec.m1 {
            M1Kind::Contractive => M1::Contractive(ContractiveRen::random(
                dims,
                spec.posdef_tol,
                spec.contraction_rate_lb,
                spec.output_convention,
                spec.ren_init_std,
                rng,
            )),
            M1Kind::Lipschitz => M1::Lipschitz(LipschitzRen::random(
                dims,
                spec.gamma,
                spec.posdef_tol,
                spec.ren_init_std,
                rng,
            )),
        };
        let mlp = (spec.variant == Variant::Rpb).then(|| {
            let mut widths =
                vec![state_dim + reference_dim + spec.m2_inputs.extra_len(reference_dim)];
            widths.extend(&spec.mlp_hidden);
            widths.push(reference_dim);
            let mut m = match spec.mlp_init {
                MlpInit::Normal => {
                    Mlp::random(&widths, spec.mlp_activation, spec.mlp_init_std, rng)
                }
                MlpInit::Pytorch => Mlp::random_pytorch(&widths, spec.mlp_activation, rng),
            };
            m.lipschitz = spec.m2_lipschitz;
            m
        });
        Self {
            variant: spec.variant,
            amplification: spec.amplification,
            ren: Some(ren),
            mlp,
            m1_bound: spec.m1_bound,
            m1_inputs: spec.m1_inputs,
            m2_inputs: if spec.variant == Variant::Rpb {
                spec.m2_inputs
            } else {
                M2Inputs::default()
            },
        }
    }

    /// Checks the parts that the variant needs against the plant's dimensions, and the settings
    /// the guarantees rest on (`check_settings`): what a checkpoint must pass to be used.
    pub fn check(&self, state_dim: usize, reference_dim: usize) -> Result<(), String> {
        self.check_dims(state_dim, reference_dim)?;
        match self.variant {
            Variant::Base => Ok(()),
            _ => self.check_settings(),
        }
    }

    /// The structural half of `check`: the variant's parts exist and fit the plant's dimensions.
    /// Settings outside the certified ranges (e.g. a contraction rate below 1) still compute;
    /// the golden parity tests use this to reproduce reference files with any setting.
    pub fn check_dims(&self, state_dim: usize, reference_dim: usize) -> Result<(), String> {
        match (self.variant, &self.ren, &self.mlp) {
            (Variant::Base, None, None)
                if self.m1_inputs.is_w_hat_only() && self.m2_inputs.is_paper() =>
            {
                return Ok(());
            }
            (Variant::Base, None, None) => {
                return Err("the base controller has no M1 or M2 to receive other inputs".into());
            }
            (Variant::Bpb, _, None) if !self.m2_inputs.is_paper() => {
                return Err("bPB has no M2 to receive the relative positions".into());
            }
            (Variant::Base, _, _) => return Err("the base controller has no parameters".into()),
            (Variant::Bpb, Some(_), None) | (Variant::Rpb, Some(_), Some(_)) => {}
            (v, _, _) => {
                return Err(format!(
                    "variant {v} needs {}",
                    if v == Variant::Rpb {
                        "a REN and an MLP"
                    } else {
                        "a REN and no MLP"
                    }
                ));
            }
        }
        if let Some(ren) = &self.ren {
            ren.check_shapes()?;
            let d = ren.dims();
            let input = self.m1_inputs.input_dim(state_dim, reference_dim);
            if d.input != input || d.output != reference_dim {
                return Err(format!(
                    "the REN maps {} inputs to {} outputs; the plant needs {input} → {reference_dim} (M1's inputs {:?})",
                    d.input,
                    d.output,
                    self.m1_inputs.names()
                ));
            }
        }
        if let Some(mlp) = &self.mlp {
            mlp.check_shapes()?;
            let input = state_dim + reference_dim + self.m2_inputs.extra_len(reference_dim);
            if mlp.input_dim() != input || mlp.output_dim() != reference_dim {
                return Err(format!(
                    "the MLP maps {} inputs to {} outputs; the plant needs {input} → {reference_dim} (M2's inputs {:?})",
                    mlp.input_dim(),
                    mlp.output_dim(),
                    self.m2_inputs.names()
                ));
            }
            if !self.m2_inputs.is_paper() && !reference_dim.is_multiple_of(2) {
                return Err(format!(
                    "M2's relative positions need planar agents (a reference of 2 per agent), not {reference_dim} components"
                ));
            }
        }
        Ok(())
    }

    pub fn num_params(&self) -> usize {
        self.ren.as_ref().map_or(0, M1::num_params) + self.mlp.as_ref().map_or(0, Mlp::num_params)
    }

    /// The settings the guarantees rest on, in the ranges a config allows: a positive ε and a
    /// contraction rate ρ ≥ 1 (contraction holds only then), a positive γ, finite
    /// amplification, positive bounds.
    fn check_settings(&self) -> Result<(), String> {
        let positive = |x: f64| x.is_finite() && x > 0.0;
        if !self.amplification.is_finite() {
            return Err(format!(
                "amplification {} is not finite",
                self.amplification
            ));
        }
        match &self.ren {
            Some(M1::Contractive(r)) => {
                if !positive(r.posdef_tol) {
                    return Err(format!("REN posdef_tol {} is not positive", r.posdef_tol));
                }
                if !(r.contraction_rate_lb.is_finite() && r.contraction_rate_lb >= 1.0) {
                    return Err(format!(
                        "REN contraction_rate_lb {} is below 1: the REN need not contract",
                        r.contraction_rate_lb
                    ));
                }
            }
            Some(M1::Lipschitz(r)) if !positive(r.gamma) || !positive(r.posdef_tol) => {
                return Err(format!(
                    "Lipschitz REN gamma {} / posdef_tol {} must be positive",
                    r.gamma, r.posdef_tol
                ));
            }
            Some(M1::Lipschitz(_)) => {}
            None => {}
        }
        if let Some(b) = self.m1_bound
            && !positive(b)
        {
            return Err(format!("m1_bound {b} is not positive"));
        }
        if let Some(l) = self.mlp.as_ref().and_then(|m| m.lipschitz)
            && !positive(l)
        {
            return Err(format!("the MLP's Lipschitz constant {l} is not positive"));
        }
        Ok(())
    }

    /// All parameters as one vector (REN tensors, then MLP layers).
    pub fn flat_params(&self) -> Vec<f64> {
        let mut v = Vec::with_capacity(self.num_params());
        if let Some(ren) = &self.ren {
            for (_, t) in ren.tensors() {
                v.extend_from_slice(t.as_slice());
            }
        }
        if let Some(mlp) = &self.mlp {
            for t in mlp.tensors() {
                v.extend_from_slice(t);
            }
        }
        v
    }

    /// Overwrites the parameters from a vector laid out as [`Self::flat_params`].
    pub fn set_flat_params(&mut self, flat: &[f64]) {
        assert_eq!(flat.len(), self.num_params(), "parameter vector length");
        let mut off = 0;
        let mut take = |dst: &mut [f64]| {
            dst.copy_from_slice(&flat[off..off + dst.len()]);
            off += dst.len();
        };
        if let Some(ren) = &mut self.ren {
            for t in ren.tensors_mut() {
                take(t.as_mut_slice());
            }
        }
        if let Some(mlp) = &mut self.mlp {
            for t in mlp.tensors_mut() {
                take(t);
            }
        }
    }

    /// A controller of the same shape whose parameters are `flat` (e.g. a gradient), so that
    /// tensors can be addressed by name.
    pub fn with_flat_params(&self, flat: &[f64]) -> Self {
        let mut c = self.clone();
        c.set_flat_params(flat);
        c
    }

    /// Names of the flat-vector blocks, with their lengths.
    pub fn param_blocks(&self) -> Vec<(String, usize)> {
        let mut v = Vec::new();
        if let Some(ren) = &self.ren {
            for (name, t) in ren.tensors() {
                v.push((format!("ren.{name}"), t.as_slice().len()));
            }
        }
        if let Some(mlp) = &self.mlp {
            for (i, l) in mlp.layers.iter().enumerate() {
                v.push((format!("mlp.{i}.weight"), l.weight.as_slice().len()));
                v.push((format!("mlp.{i}.bias"), l.bias.len()));
            }
        }
        v
    }

    /// Derives the hot-path form (once per parameter update).
    pub fn compile(&self) -> CompiledController {
        CompiledController {
            variant: self.variant,
            amplification: self.amplification,
            m1_bound: self.m1_bound,
            ren: self.ren.as_ref().map(M1::compile),
            mlp: self.mlp.as_ref().map(Mlp::compile),
            m1_reference_change: self.ren.is_some() && self.m1_inputs.reference_change,
            m2_relative_positions: self.mlp.is_some() && self.m2_inputs.relative_positions,
        }
    }
}

/// Gradients with respect to the explicit form, accumulated over steps and rollouts.
#[derive(Clone, Debug, PartialEq)]
pub struct ControllerGrads {
    pub ren: Option<RenGrads>,
    pub mlp: Option<Mlp>,
}

impl ControllerGrads {
    pub fn zeros(c: &Controller) -> Self {
        Self {
            ren: c.ren.as_ref().map(|r| RenGrads::zeros(r.dims())),
            mlp: c.mlp.as_ref().map(Mlp::zeros_like),
        }
    }

    pub fn fill_zero(&mut self) {
        if let Some(r) = &mut self.ren {
            r.fill_zero();
        }
        if let Some(m) = &mut self.mlp {
            for t in m.tensors_mut() {
                t.fill(0.0);
            }
        }
    }

    pub fn add(&mut self, other: &ControllerGrads) {
        if let (Some(a), Some(b)) = (&mut self.ren, &other.ren) {
            a.add(b);
        }
        if let (Some(a), Some(b)) = (&mut self.mlp, &other.mlp) {
            a.add(b);
        }
    }

    /// Pulls back to the free parameters and flattens as [`Controller::flat_params`].
    pub fn to_flat(&self, controller: &Controller, compiled: &CompiledController) -> Vec<f64> {
        let mut v = Vec::new();
        if let (Some(g), Some(ren), Some(free)) = (&self.ren, &compiled.ren, &controller.ren) {
            v.extend(free.param_grads_flat(&ren.implicit_grads(g)));
        }
        if let (Some(m), Some(free)) = (&self.mlp, &controller.mlp) {
            for t in free.pull_back(m).tensors() {
                v.extend_from_slice(t);
            }
        }
        v
    }
}

#[cfg(test)]
mod tests;
