//! What `rpb certify` is asked ([`Request`]) and its answer for a trained controller
//! ([`certify_run`]): the checks of the request (gains, search sizes and the work they would
//! take), the references of the test scenarios at which M's gain is estimated, where α(Fˣ)
//! comes from (given, the true plant's, the plant family's or the model's), α_Δ, and the
//! certificate with its notes.

use super::{
    CHANGING_REFERENCE_NOTE, Certificate, MismatchGain, PlantGain, Scope, SearchSettings, certify,
    mismatch, plant_gain, quantity::short_number,
};
use crate::core::controller::Controller;
use crate::core::plant::{BuiltinPlant, Plant};
use crate::experiment::config::Experiment;
use crate::experiment::error::{Error, Result};
use crate::experiment::eval::with_mismatch;
use crate::experiment::scenario::{SetKind, scenario_set};

/// The options of `rpb certify`, as given.
#[derive(Clone, Debug, PartialEq)]
pub struct Request {
    /// α_Δ given (`--mismatch-gain`).
    pub mismatch_gain: Option<f64>,
    /// A true plant (`--mismatch`, e.g. `mass=+10%`); else the run's `[true_plant]`, if any.
    pub mismatch: Option<String>,
    /// α(Fˣ) given (`--plant-gain`).
    pub plant_gain: Option<f64>,
    /// Steps of the search for α(M).
    pub horizon: usize,
    /// Steps of the searches for α(Fˣ) and α_Δ.
    pub plant_horizon: usize,
    /// Random starts of each search.
    pub restarts: usize,
}

/// Searches of more map steps than this are refused: hours of work.
pub(crate) const MAX_SEARCH_STEPS: u128 = 2_000_000_000;

impl Request {
    /// Refuses a negative or non-finite gain, a search size of 0, and searches that would
    /// take hours, before anything is loaded.
    pub fn check(&self) -> Result<()> {
        for (name, v) in [
            ("--mismatch-gain", self.mismatch_gain),
            ("--plant-gain", self.plant_gain),
        ] {
            if let Some(x) = v
                && !(x.is_finite() && x >= 0.0)
            {
                return Err(Error::input(
                    format!("{name} {x}: expected a gain ≥ 0"),
                    "gains are non-negative numbers",
                ));
            }
        }
        if self.horizon == 0 || self.plant_horizon == 0 || self.restarts == 0 {
            return Err(Error::input(
                "--horizon, --plant-horizon and --restarts must be at least 1",
                "omit them for the defaults",
            ));
        }
        let steps = self.search_steps();
        if steps > MAX_SEARCH_STEPS {
            return Err(Error::input(
                format!(
                    "--restarts {} --horizon {} --plant-horizon {}: the gain searches would run {steps} map steps, hours of work",
                    self.restarts, self.horizon, self.plant_horizon
                ),
                "use at most a few hundred restarts and a few thousand steps",
            ));
        }
        Ok(())
    }

    /// The map steps of every search: each runs (restarts + 2 sinusoids) × iterations × 4
    /// sequence maps, M's at 3 references of `horizon` steps, Fˣ's and Δ's of
    /// `plant_horizon` steps.
    pub(crate) fn search_steps(&self) -> u128 {
        (self.restarts as u128 + 2)
            * SearchSettings::default().iterations as u128
            * 4
            * (3 * self.horizon as u128 + 2 * self.plant_horizon as u128)
    }

    /// The settings of the empirical searches.
    pub fn search(&self) -> SearchSettings {
        SearchSettings {
            horizon: self.horizon,
            plant_horizon: self.plant_horizon,
            restarts: self.restarts,
            ..Default::default()
        }
    }
}

/// The references at which M's (reference-dependent) gain is estimated: every target, in
/// order, of the first three test scenarios; the plant and mismatch searches hold the first.
pub fn test_references(exp: &Experiment) -> Result<Vec<Vec<f64>>> {
    let mut data = exp.data.clone();
    data.n_test = data.n_test.min(3);
    let scenarios = scenario_set(&data, exp.seed, SetKind::Test)
        .map_err(|m| Error::input(m, "check the [data] section"))?;
    Ok(scenarios
        .iter()
        .flat_map(|s| targets(&s.reference))
        .collect())
}

/// The targets of a reference sequence, in order (one for a constant reference).
fn targets(reference: &[Vec<f64>]) -> Vec<Vec<f64>> {
    let mut v: Vec<Vec<f64>> = Vec::new();
    for r in reference {
        if v.last() != Some(r) {
            v.push(r.clone());
        }
    }
    v
}

/// The certificate of `controller`, trained on `exp`, for `request`; `references` are
/// [`test_references`] (checked before this runs the searches). `Err` only for a bad
/// `--mismatch`.
///
/// # Example
///
/// ```
/// use rpb::prelude::*;
///
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// # let text = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/quick.toml"));
/// # let exp = Experiment::from_str(text, "quick.toml", "quick")?;
/// let controller = Controller::random(&exp.controller, exp.state_dim(), exp.reference_dim(), &mut Rng::seed_from_u64(1));
/// // Small searches; the paper's α(Fˣ) = 1 is given rather than certified by the SDP.
/// let request = Request { mismatch_gain: None, mismatch: None, plant_gain: Some(1.0), horizon: 40, plant_horizon: 40, restarts: 1 };
/// request.check()?;
/// let references = test_references(&exp)?;
/// let cert: Certificate = certify_run(&request, &exp, &controller, &references[..1])?;
/// println!("{}", cert.summary());
/// # Ok(())
/// # }
/// ```
pub fn certify_run(
    request: &Request,
    exp: &Experiment,
    controller: &Controller,
    references: &[Vec<f64>],
) -> Result<Certificate> {
    let r0 = references
        .first()
        .cloned()
        .unwrap_or_else(|| vec![0.0; exp.plant.reference_dim()]);
    let search = request.search();
    // The true plant: --mismatch, else the run's [true_plant], else unknown.
    let true_exp = with_mismatch(exp.clone(), request.mismatch.as_deref())?;
    let true_plant = true_exp.true_plant.as_ref();
    let plant_gain = plant_gain_for(request.plant_gain, true_plant, exp, &r0, &search);
    let mismatch = mismatch_gain_for(request.mismatch_gain, true_plant, exp, &r0, &search);
    let mut cert = certify(
        controller, &exp.plant, references, plant_gain, mismatch, search,
    );
    if changes_reference(exp) {
        cert.notes.push(CHANGING_REFERENCE_NOTE.into());
    }
    Ok(cert)
}

/// α(Fˣ): given (beside an estimate for the true plant, or the model), else the true
/// plant's, else every member's of the run's plant family, else the model's.
fn plant_gain_for(
    given: Option<f64>,
    true_plant: Option<&BuiltinPlant>,
    exp: &Experiment,
    r0: &[f64],
    search: &SearchSettings,
) -> PlantGain {
    if let Some(g) = given {
        let (plant, of) = match true_plant {
            Some(tp) => (tp, describe_true_plant(tp)),
            None => (
                &exp.plant,
                "the true plant (the estimate is the model's)".to_string(),
            ),
        };
        let estimate =
            plant_gain::estimate(plant, plant_gain::lurie_form(plant).as_ref(), r0, search);
        return plant_gain::given(g, estimate, of);
    }
    match (true_plant, &exp.training.plant_family) {
        (Some(tp), _) => {
            plant_gain::of_plant(tp, Scope::TruePlant, describe_true_plant(tp), r0, search)
        }
        (None, Some(family)) => plant_gain::of_family(&exp.plant, family, r0, search),
        (None, None) => plant_gain::of_plant(
            &exp.plant,
            Scope::Model,
            "the controller's model (no true plant given)",
            r0,
            search,
        ),
    }
}

/// α_Δ: given, else between the model and the true plant, else none.
fn mismatch_gain_for(
    given: Option<f64>,
    true_plant: Option<&BuiltinPlant>,
    exp: &Experiment,
    r0: &[f64],
    search: &SearchSettings,
) -> Option<MismatchGain> {
    match (given, true_plant) {
        (Some(g), _) => Some(mismatch::given(g)),
        (None, Some(tp)) => Some(mismatch::of_plants(&exp.plant, tp, r0, search)),
        (None, None) => None,
    }
}

/// "the true plant (mass = 1.1, …)": every physical parameter it has.
fn describe_true_plant(p: &BuiltinPlant) -> String {
    let values: Vec<String> = p
        .parameter_names()
        .iter()
        .filter_map(|n| p.parameter(n).map(|v| format!("{n} = {}", short_number(v))))
        .collect();
    format!("the true plant ({})", values.join(", "))
}

/// Whether the experiment's training or test references change during a rollout.
fn changes_reference(exp: &Experiment) -> bool {
    exp.data.reference.switches()
        || exp
            .data
            .test_reference
            .as_ref()
            .is_some_and(|r| r.switches())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn request() -> Request {
        Request {
            mismatch_gain: None,
            mismatch: None,
            plant_gain: None,
            horizon: 40,
            plant_horizon: 400,
            restarts: 8,
        }
    }

    fn refused(r: Request) -> String {
        match r.check() {
            Err(e @ Error::Input { .. }) => e.to_string(),
            other => panic!("{r:?}: {other:?}"),
        }
    }

    #[test]
    fn the_defaults_pass_and_bad_gains_or_sizes_are_refused_with_the_flag() {
        assert!(request().check().is_ok());
        let e = refused(Request {
            plant_gain: Some(-1.0),
            ..request()
        });
        assert!(e.starts_with("--plant-gain -1: expected a gain ≥ 0"), "{e}");
        let e = refused(Request {
            mismatch_gain: Some(f64::NAN),
            ..request()
        });
        assert!(e.starts_with("--mismatch-gain NaN"), "{e}");
        let e = refused(Request {
            restarts: 0,
            ..request()
        });
        assert!(e.contains("must be at least 1"), "{e}");
    }

    #[test]
    fn the_work_budget_counts_every_search_step() {
        // (8 + 2) restarts × 150 iterations × 4 maps × (3 · 40 + 2 · 400) steps.
        assert_eq!(request().search_steps(), 10 * 150 * 4 * 920);
        let big = Request {
            restarts: 100_000,
            plant_horizon: 100_000,
            ..request()
        };
        assert!(big.search_steps() > MAX_SEARCH_STEPS);
        let e = refused(big);
        assert!(e.contains("12007440144000 map steps, hours of work"), "{e}");
        // Just under the budget passes.
        let edge = Request {
            restarts: 1,
            horizon: 1,
            plant_horizon: 555_554,
            ..request()
        };
        assert!(
            edge.search_steps() <= MAX_SEARCH_STEPS,
            "{}",
            edge.search_steps()
        );
        assert!(edge.check().is_ok());
    }

    #[test]
    fn targets_of_waypoints_keep_their_order_and_a_constant_reference_gives_one() {
        let r = |x: f64| vec![x, -x];
        let seq = vec![r(1.0), r(1.0), r(2.0), r(2.0), r(1.0)];
        assert_eq!(targets(&seq), vec![r(1.0), r(2.0), r(1.0)]);
        assert_eq!(targets(&vec![r(3.0); 5]), vec![r(3.0)]);
        assert!(targets(&[]).is_empty());
    }

    fn quick() -> Experiment {
        Experiment::from_str_with(
            include_str!("../../../configs/quick.toml"),
            "quick.toml",
            "quick",
            &crate::experiment::config::Overrides::default(),
        )
        .unwrap()
    }

    fn small(r: Request) -> Request {
        Request {
            horizon: 5,
            plant_horizon: 20,
            restarts: 1,
            ..r
        }
    }

    /// The five sources of α(Fˣ) and of α_Δ, chosen from the request and the run, without the
    /// command line.
    #[test]
    fn the_plant_gain_comes_from_the_request_the_true_plant_or_the_model() {
        let exp = quick();
        let refs = test_references(&exp).unwrap();
        assert_eq!(
            refs.len(),
            3,
            "one target for each of the first three scenarios"
        );
        let base = Controller::base();
        let cert = |r: Request| certify_run(&small(r), &exp, &base, &refs).unwrap();
        // Nothing given: the model's, certified by the Lur'e LMI; no mismatch, no verdict.
        let c = cert(request());
        assert_eq!(c.plant_gain_scope, Scope::Model);
        assert_eq!(
            c.plant_gain_of,
            "the controller's model (no true plant given)"
        );
        assert!(c.plant_gain.is_bound(), "{:?}", c.plant_gain);
        assert!(c.mismatch.is_none());
        // Given, with no true plant: the estimate beside it is the model's.
        let c = cert(Request {
            plant_gain: Some(30.0),
            ..request()
        });
        assert_eq!(c.plant_gain_scope, Scope::Given);
        assert_eq!(
            c.plant_gain_of,
            "the true plant (the estimate is the model's)"
        );
        assert_eq!(c.plant_gain.value, Some(30.0));
        // A true plant: its own bound, and α_Δ between it and the model.
        let c = cert(Request {
            mismatch: Some("b2=+30%".into()),
            ..request()
        });
        assert_eq!(c.plant_gain_scope, Scope::TruePlant);
        assert!(
            c.plant_gain_of.starts_with("the true plant (mass = "),
            "{}",
            c.plant_gain_of
        );
        assert!(c.mismatch.is_some() && c.mismatch_gain.value.is_some());
        // Given with a true plant: given, described as the true plant.
        let c = cert(Request {
            mismatch: Some("b2=+30%".into()),
            plant_gain: Some(30.0),
            mismatch_gain: Some(0.001),
            ..request()
        });
        assert_eq!(c.plant_gain_scope, Scope::Given);
        assert!(
            c.plant_gain_of.starts_with("the true plant (mass = "),
            "{}",
            c.plant_gain_of
        );
        assert_eq!(c.mismatch_gain.value, Some(0.001));
        // A bad mismatch is bad input.
        let e = certify_run(
            &small(Request {
                mismatch: Some("nonsense=1".into()),
                ..request()
            }),
            &exp,
            &base,
            &refs,
        )
        .err()
        .unwrap();
        assert_eq!(e.exit_code(), 2, "{e}");
    }

    #[test]
    fn the_true_plant_is_described_by_its_parameters() {
        let p = BuiltinPlant::Robots(crate::core::plant::Robots::paper(2));
        let d = describe_true_plant(&p);
        assert!(d.starts_with("the true plant (mass = "), "{d}");
        assert!(d.contains("b2 = "), "{d}");
    }
}
