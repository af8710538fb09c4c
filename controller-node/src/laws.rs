//! The control laws: pure functions of the area's own seven measured states and the
//! controller's own memory. Never another area's state, never the disturbance inputs.

use nalgebra::{DMatrix, SVector};
use plant_node::model::{signed_power, state_index, AreaModel, AreaState, STATE_DIM};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

use crate::design::{design_surface, DesignError, SurfaceDesign};

/// Which law runs in an area.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ControllerKind {
    Gitsmc,
    Pi,
    /// No secondary command: primary response and the area's own dE loop only.
    None,
}

impl ControllerKind {
    pub fn name(self) -> &'static str {
        match self {
            ControllerKind::Gitsmc => "gitsmc",
            ControllerKind::Pi => "pi",
            ControllerKind::None => "none",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "gitsmc" => Some(ControllerKind::Gitsmc),
            "pi" => Some(ControllerKind::Pi),
            "none" => Some(ControllerKind::None),
            _ => None,
        }
    }
}

/// How the GITSMC surface row vartheta is chosen.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SurfaceChoice {
    /// LQ-optimal sliding surface of the local model (Utkin and Young 1978); the default.
    Designed,
    /// The paper's Appendix B row `[0 0 0 0 1/(K_g/T_g) 0 0]`: shown to fail on purpose.
    PaperLiteral,
    /// A user-given row (normalised so that vartheta B = 1).
    Explicit,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GitsmcConfig {
    pub surface: SurfaceChoice,
    /// Used when `surface = "explicit"`.
    pub surface_row: Option<[f64; STATE_DIM]>,
    pub design: SurfaceDesign,
    /// Weight of the integral of x in the surface (1/s).
    pub lambda1: f64,
    /// Weight of the integral of sig(x)^alpha in the surface.
    pub lambda2: f64,
    /// Exponent of the signed power, 1 < alpha < 2 as in the paper.
    pub alpha: f64,
    /// Proportional reaching gain (1/s).
    pub eta1: f64,
    /// Switching reaching gain (pu/s of Theta).
    pub eta2: f64,
    /// Boundary-layer width phi of Theta/|Theta| (0 = the discontinuous sign, as printed).
    pub boundary_layer: f64,
}

impl Default for GitsmcConfig {
    fn default() -> Self {
        GitsmcConfig {
            surface: SurfaceChoice::Designed,
            surface_row: None,
            design: SurfaceDesign::default(),
            // The paper's lambda = 24 and a 10x stronger LQ design give 80x lower ISE but no
            // delay margin at all; these defaults keep 0.14 s (docs/controller-design.md,
            // deploy/scenarios/paper-aggressive.toml has the fast tuning).
            lambda1: 5.0,
            lambda2: 5.0,
            alpha: 1.7,
            eta1: 1.0,
            eta2: 0.01,
            boundary_layer: 0.005,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PiConfig {
    /// Proportional gain on ACE (pu/pu).
    pub kp: f64,
    /// Integral gain on ACE (1/s).
    pub ki: f64,
}

impl Default for PiConfig {
    /// The paper-style PI, fixed before GITSMC was tuned (docs/paper-fidelity.md gives the source).
    fn default() -> Self {
        PiConfig { kp: 0.1, ki: 0.05 }
    }
}

/// Everything a controller node needs besides its area's nominal model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerConfig {
    pub kind: ControllerKind,
    pub gitsmc: GitsmcConfig,
    pub pi: PiConfig,
    /// Sampled operation (AGC cycle, s): the law runs every `sample_period_s` and holds its
    /// output in between. None = every control period.
    pub sample_period_s: Option<f64>,
    /// Optional controller-side output limit |mu| <= limit (PI integrates conditionally).
    pub command_limit_pu: Option<f64>,
    /// Per-area changes, keyed by the 1-based area number: area i runs this configuration
    /// with the fields of its table replaced and every other field inherited (nested tables
    /// merge key by key, so `[controller.area.2.pi] kp = 0.3` keeps the grid's `ki`). Areas
    /// are run by different operators, each with its own law and tuning. Resolved by
    /// [`ControllerConfig::for_area`]; a controller node is given its area's resolved
    /// configuration, without tables. Untyped here because a table is partial; the
    /// coordinator's scenario loader checks each one against this type, with its line.
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub area: BTreeMap<String, serde_json::Value>,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        ControllerConfig {
            kind: ControllerKind::Gitsmc,
            gitsmc: GitsmcConfig::default(),
            pi: PiConfig::default(),
            sample_period_s: None,
            command_limit_pu: None,
            area: BTreeMap::new(),
        }
    }
}

/// What [`ControllerConfig::label`] calls a grid whose areas run different kinds of law.
pub const MIXED_LABEL: &str = "mixed";

/// A per-area table of [`ControllerConfig::area`] that does not make a configuration.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("controller.area.{area}: {message}")]
pub struct AreaOverrideError {
    /// 1-based, as in the table's key.
    pub area: usize,
    pub message: String,
}

impl ControllerConfig {
    /// The configuration area `area` (0-based) runs: this one with its `area` table merged in,
    /// and no tables of its own.
    pub fn for_area(&self, area: usize) -> Result<ControllerConfig, AreaOverrideError> {
        let mut base = self.clone();
        let table = base.area.remove(&(area + 1).to_string());
        base.area.clear();
        let Some(table) = table else {
            return Ok(base);
        };
        let fail = |message: String| AreaOverrideError {
            area: area + 1,
            message,
        };
        if !table.is_object() {
            return Err(fail(format!("must be a table, not `{table}`")));
        }
        // Through JSON values: f64 -> Number -> f64 is exact, so inherited fields keep their bits.
        let mut merged = serde_json::to_value(&base).map_err(|e| fail(e.to_string()))?;
        merge_into(&mut merged, table);
        let resolved: ControllerConfig =
            serde_json::from_value(merged).map_err(|e| fail(e.to_string()))?;
        if !resolved.area.is_empty() {
            return Err(fail(
                "an area's table cannot hold `area` tables of its own".to_string(),
            ));
        }
        Ok(resolved)
    }

    /// The kind of law each of `areas` areas runs (an unusable table counts as the grid's kind;
    /// building that area's law reports it).
    pub fn kinds(&self, areas: usize) -> Vec<ControllerKind> {
        (0..areas)
            .map(|i| self.for_area(i).map_or(self.kind, |c| c.kind))
            .collect()
    }

    /// The name results go by: the kind every area runs, or [`MIXED_LABEL`].
    pub fn label(&self, areas: usize) -> String {
        let kinds = self.kinds(areas);
        match kinds.first() {
            Some(first) if kinds.iter().any(|k| k != first) => MIXED_LABEL.to_string(),
            Some(first) => first.name().to_string(),
            None => self.kind.name().to_string(),
        }
    }

    /// Every area on `kind`: `--controller` compares laws on the whole grid. The areas' own
    /// tunings stay (a PI area's gains apply when it runs PI).
    pub fn uniform(&self, kind: ControllerKind) -> ControllerConfig {
        let mut c = self.clone();
        c.kind = kind;
        for table in c.area.values_mut() {
            if let Some(t) = table.as_object_mut() {
                t.remove("kind");
            }
        }
        c
    }
}

/// `patch` over `target`: tables merge key by key, anything else replaces.
fn merge_into(target: &mut serde_json::Value, patch: serde_json::Value) {
    match (target, patch) {
        (serde_json::Value::Object(t), serde_json::Value::Object(p)) => {
            for (key, value) in p {
                match t.get_mut(&key) {
                    Some(slot) => merge_into(slot, value),
                    None => {
                        t.insert(key, value);
                    }
                }
            }
        }
        (slot, value) => *slot = value,
    }
}

/// A discrete linear description `xi(k+1) = A xi + B x`, `mu = C xi + D x` of a law, for the
/// closed-loop spectrum.
#[derive(Debug, Clone)]
pub struct LinearLaw {
    pub a: DMatrix<f64>,
    pub b: DMatrix<f64>,
    pub c: DMatrix<f64>,
    pub d: DMatrix<f64>,
}

/// What every law offers its runtime.
pub trait ControlLaw: Send {
    /// The command for this control period's measurement; advances the law's memory by one period.
    fn command(&mut self, measurement: &AreaState) -> f64;
    /// The command for the measurement of `step`; laws that depend on the step override it,
    /// everything else is step-independent.
    fn command_at(&mut self, _step: u64, measurement: &AreaState) -> f64 {
        self.command(measurement)
    }
    /// While frozen, the law's integrators do not advance (the runtime freezes them on stale
    /// measurements so that missing data does not wind them up).
    fn set_frozen(&mut self, _frozen: bool) {}
    /// Joining a run in progress: sets the law's memory so that it starts from `x` without a
    /// bump. PI: its integrator makes the first command equal `applied_command_pu` (what the
    /// plant applies now). GITSMC: its integral makes Theta = 0 (on the sliding surface, no
    /// reaching phase); its first command is then the equivalent control, which need not equal
    /// the applied command.
    fn align_to(&mut self, _x: &AreaState, _applied_command_pu: f64) {}
    /// A scalar diagnostic (the sliding variable for GITSMC, the ACE integral for PI).
    fn diagnostic(&self) -> f64 {
        0.0
    }
    /// The linearisation around the origin, where the law has one.
    fn linearization(&self) -> Option<LinearLaw> {
        None
    }
}

/// Builds the law of `config` (its `area` table merged in) for area `area` (0-based) with nominal model `nominal`, run every
/// `control_period_s`.
pub fn build_law(
    config: &ControllerConfig,
    nominal: &AreaModel,
    control_period_s: f64,
    area: usize,
) -> Result<Box<dyn ControlLaw>, DesignError> {
    let resolved;
    let config = if config.area.is_empty() {
        config
    } else {
        resolved = config
            .for_area(area)
            .map_err(|e| DesignError::AreaOverride(e.to_string()))?;
        &resolved
    };
    let period = match config.sample_period_s {
        Some(p) => p,
        None => control_period_s,
    };
    let inner: Box<dyn ControlLaw> = match config.kind {
        ControllerKind::Gitsmc => Box::new(Gitsmc::new(&config.gitsmc, nominal, period)?),
        ControllerKind::Pi => Box::new(Pi::new(
            &config.pi,
            nominal.bias_beta_pu,
            period,
            config.command_limit_pu,
        )),
        ControllerKind::None => Box::new(NoControl),
    };
    let limited: Box<dyn ControlLaw> = match (config.kind, config.command_limit_pu) {
        (ControllerKind::Gitsmc, Some(limit)) => Box::new(Limited { inner, limit }),
        _ => inner,
    };
    Ok(match config.sample_period_s {
        Some(p) => {
            let every = (p / control_period_s).round().max(1.0) as u64;
            Box::new(SampleAndHold {
                inner: limited,
                every,
                count: 0,
                held: 0.0,
            })
        }
        None => limited,
    })
}

/// `mu = 0`.
pub struct NoControl;

impl ControlLaw for NoControl {
    fn command(&mut self, _: &AreaState) -> f64 {
        0.0
    }
    fn linearization(&self) -> Option<LinearLaw> {
        Some(LinearLaw {
            a: DMatrix::zeros(0, 0),
            b: DMatrix::zeros(0, STATE_DIM),
            c: DMatrix::zeros(1, 0),
            d: DMatrix::zeros(1, STATE_DIM),
        })
    }
}

/// PI on ACE = beta df + dP_tie, with conditional integration as anti-windup.
pub struct Pi {
    kp: f64,
    ki: f64,
    beta: f64,
    period_s: f64,
    limit: Option<f64>,
    integral: f64,
    frozen: bool,
}

impl Pi {
    pub fn new(config: &PiConfig, beta: f64, period_s: f64, limit: Option<f64>) -> Self {
        Pi {
            kp: config.kp,
            ki: config.ki,
            beta,
            period_s,
            limit,
            integral: 0.0,
            frozen: false,
        }
    }
}

impl ControlLaw for Pi {
    fn command(&mut self, x: &AreaState) -> f64 {
        let ace = self.beta * x[state_index::FREQUENCY] + x[state_index::TIE_LINE];
        let raw = -(self.kp * ace + self.ki * self.integral);
        let mu = match self.limit {
            Some(l) => raw.clamp(-l, l),
            None => raw,
        };
        // Integrate only while the output is not saturated in the direction the error pushes.
        let saturated = mu != raw && (raw - mu).signum() == (-ace).signum();
        if !saturated && !self.frozen {
            self.integral += self.period_s * ace;
        }
        mu
    }
    fn set_frozen(&mut self, frozen: bool) {
        self.frozen = frozen;
    }
    fn align_to(&mut self, x: &AreaState, applied_command_pu: f64) {
        let ace = self.beta * x[state_index::FREQUENCY] + x[state_index::TIE_LINE];
        if self.ki != 0.0 {
            self.integral = -(applied_command_pu + self.kp * ace) / self.ki;
        }
    }
    fn diagnostic(&self) -> f64 {
        self.integral
    }
    fn linearization(&self) -> Option<LinearLaw> {
        let mut ace_row = DMatrix::zeros(1, STATE_DIM);
        ace_row[(0, state_index::FREQUENCY)] = self.beta;
        ace_row[(0, state_index::TIE_LINE)] = 1.0;
        Some(LinearLaw {
            a: DMatrix::from_element(1, 1, 1.0),
            b: &ace_row * self.period_s,
            c: DMatrix::from_element(1, 1, -self.ki),
            d: ace_row * -self.kp,
        })
    }
}

/// Global integral terminal sliding mode control with the constant-plus-proportional reaching law.
///
/// `Theta = vartheta (x + lambda1 int x + lambda2 int sig(x)^alpha)`; the controller stores the
/// integral part as one scalar. `mu = -(vartheta B0)^-1 (vartheta A0 x + lambda1 vartheta x +
/// lambda2 vartheta sig(x)^alpha + eta1 Theta + eta2 sw(Theta))`, with `sw` the sign or its
/// boundary-layer saturation. The integral is advanced by forward Euler over the period, which is
/// exact for the sampled implementation.
pub struct Gitsmc {
    row: SVector<f64, STATE_DIM>,
    row_a: SVector<f64, STATE_DIM>,
    inv_row_b: f64,
    lambda1: f64,
    lambda2: f64,
    alpha: f64,
    eta1: f64,
    eta2: f64,
    boundary_layer: f64,
    period_s: f64,
    integral: f64,
    theta: f64,
    frozen: bool,
}

impl Gitsmc {
    pub fn new(
        config: &GitsmcConfig,
        nominal: &AreaModel,
        period_s: f64,
    ) -> Result<Self, DesignError> {
        let row = surface_row(config, nominal, period_s)?;
        let row_b = row.dot(&nominal.b);
        if row_b.abs() < 1e-12 {
            return Err(DesignError::SingularInputGain);
        }
        Ok(Gitsmc {
            row,
            row_a: nominal.a.transpose() * row,
            inv_row_b: 1.0 / row_b,
            lambda1: config.lambda1,
            lambda2: config.lambda2,
            alpha: config.alpha,
            eta1: config.eta1,
            eta2: config.eta2,
            boundary_layer: config.boundary_layer,
            period_s,
            integral: 0.0,
            theta: 0.0,
            frozen: false,
        })
    }

    pub fn surface(&self) -> &SVector<f64, STATE_DIM> {
        &self.row
    }

    fn switching(&self, theta: f64) -> f64 {
        if self.boundary_layer > 0.0 {
            (theta / self.boundary_layer).clamp(-1.0, 1.0)
        } else if theta == 0.0 {
            0.0
        } else {
            theta.signum()
        }
    }
}

impl ControlLaw for Gitsmc {
    fn command(&mut self, x: &AreaState) -> f64 {
        let s = self.row.dot(x);
        let terminal: f64 = (0..STATE_DIM)
            .filter(|&k| self.row[k] != 0.0)
            .map(|k| self.row[k] * signed_power(x[k], self.alpha))
            .sum();
        let theta = s + self.integral;
        let integrand = self.lambda1 * s + self.lambda2 * terminal;
        let equivalent = self.row_a.dot(x) + integrand;
        let reaching = self.eta1 * theta + self.eta2 * self.switching(theta);
        if !self.frozen {
            self.integral += self.period_s * integrand;
        }
        self.theta = theta;
        -self.inv_row_b * (equivalent + reaching)
    }
    fn set_frozen(&mut self, frozen: bool) {
        self.frozen = frozen;
    }
    fn align_to(&mut self, x: &AreaState, _applied_command_pu: f64) {
        self.integral = -self.row.dot(x);
    }
    fn diagnostic(&self) -> f64 {
        self.theta
    }
    fn linearization(&self) -> Option<LinearLaw> {
        // alpha > 1 makes the terminal term second order at the origin (it drops out);
        // alpha = 1 makes it linear (it adds to lambda1); alpha < 1 gives it an infinite slope
        // at the origin, where the law has no linearization. Inside the boundary layer the
        // switching term is the linear gain eta2 / phi.
        let lambda = if self.lambda2 == 0.0 || self.alpha > 1.0 {
            self.lambda1
        } else if self.alpha == 1.0 {
            self.lambda1 + self.lambda2
        } else {
            return None;
        };
        let k = self.eta1
            + if self.boundary_layer > 0.0 {
                self.eta2 / self.boundary_layer
            } else {
                0.0
            };
        let row = DMatrix::from_row_slice(1, STATE_DIM, self.row.as_slice());
        let row_a = DMatrix::from_row_slice(1, STATE_DIM, self.row_a.as_slice());
        Some(LinearLaw {
            a: DMatrix::from_element(1, 1, 1.0),
            b: &row * (self.period_s * lambda),
            c: DMatrix::from_element(1, 1, -self.inv_row_b * k),
            d: (row_a + &row * (lambda + k)) * -self.inv_row_b,
        })
    }
}

fn surface_row(
    config: &GitsmcConfig,
    nominal: &AreaModel,
    period_s: f64,
) -> Result<SVector<f64, STATE_DIM>, DesignError> {
    let row = match config.surface {
        SurfaceChoice::Designed => design_surface(nominal, &config.design, period_s)?,
        SurfaceChoice::PaperLiteral => {
            let mut r = SVector::<f64, STATE_DIM>::zeros();
            // Appendix B prints vartheta_i = 1 / B_0i's governor entry.
            r[state_index::GOVERNOR] = 1.0 / nominal.b[state_index::GOVERNOR];
            r
        }
        SurfaceChoice::Explicit => {
            let given = config.surface_row.ok_or(DesignError::MissingSurfaceRow)?;
            SVector::<f64, STATE_DIM>::from_column_slice(&given)
        }
    };
    if row.iter().any(|v| !v.is_finite()) {
        return Err(DesignError::NonFinite);
    }
    Ok(row)
}

/// Output clamp for laws without their own anti-windup.
struct Limited {
    inner: Box<dyn ControlLaw>,
    limit: f64,
}

impl ControlLaw for Limited {
    fn command(&mut self, x: &AreaState) -> f64 {
        self.inner.command(x).clamp(-self.limit, self.limit)
    }
    fn command_at(&mut self, step: u64, x: &AreaState) -> f64 {
        self.inner
            .command_at(step, x)
            .clamp(-self.limit, self.limit)
    }
    fn diagnostic(&self) -> f64 {
        self.inner.diagnostic()
    }
    fn set_frozen(&mut self, frozen: bool) {
        self.inner.set_frozen(frozen)
    }
    fn align_to(&mut self, x: &AreaState, applied_command_pu: f64) {
        self.inner.align_to(x, applied_command_pu)
    }
}

/// Runs the inner law every `every` control periods and holds its output in between.
struct SampleAndHold {
    inner: Box<dyn ControlLaw>,
    every: u64,
    count: u64,
    held: f64,
}

impl ControlLaw for SampleAndHold {
    fn command(&mut self, x: &AreaState) -> f64 {
        if self.count.is_multiple_of(self.every) {
            self.held = self.inner.command(x);
        }
        self.count += 1;
        self.held
    }
    fn diagnostic(&self) -> f64 {
        self.inner.diagnostic()
    }
    fn set_frozen(&mut self, frozen: bool) {
        self.inner.set_frozen(frozen)
    }
    fn align_to(&mut self, x: &AreaState, applied_command_pu: f64) {
        self.inner.align_to(x, applied_command_pu);
        self.held = applied_command_pu;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use plant_node::Preset;

    fn model() -> AreaModel {
        Preset::Ieee39FourArea.system().model.areas[1].clone()
    }

    fn state() -> AreaState {
        let mut x = AreaState::zeros();
        x[state_index::FREQUENCY] = -0.012;
        x[state_index::TIE_LINE] = 0.03;
        x[state_index::GOVERNOR] = 0.05;
        x[state_index::MECHANICAL] = 0.04;
        x
    }

    #[test]
    fn an_area_table_replaces_its_fields_and_inherits_the_rest() {
        let mut grid = ControllerConfig::default();
        grid.pi.ki = 0.2;
        grid.gitsmc.lambda1 = 3.0;
        grid.area.insert(
            "2".into(),
            serde_json::json!({"kind": "pi", "pi": {"kp": 0.3}, "sample_period_s": 0.1}),
        );
        grid.area
            .insert("3".into(), serde_json::json!({"gitsmc": {"eta1": 2.5}}));
        let two = grid.for_area(1).unwrap();
        assert_eq!(two.kind, ControllerKind::Pi);
        assert_eq!((two.pi.kp, two.pi.ki), (0.3, 0.2));
        assert_eq!(two.sample_period_s, Some(0.1));
        assert_eq!(two.gitsmc, grid.gitsmc);
        assert!(two.area.is_empty());
        let three = grid.for_area(2).unwrap();
        assert_eq!(
            (three.kind, three.gitsmc.eta1),
            (ControllerKind::Gitsmc, 2.5)
        );
        assert_eq!(three.gitsmc.lambda1, 3.0);
        // An area without a table runs the grid's configuration, bit for bit.
        let mut plain = grid.clone();
        plain.area.clear();
        assert_eq!(grid.for_area(0).unwrap(), plain);
        assert_eq!(grid.for_area(7).unwrap(), plain);

        assert_eq!(
            grid.kinds(4),
            [
                ControllerKind::Gitsmc,
                ControllerKind::Pi,
                ControllerKind::Gitsmc,
                ControllerKind::Gitsmc
            ]
        );
        assert_eq!(grid.label(4), MIXED_LABEL);
        assert_eq!(grid.label(1), "gitsmc");
        let uniform = grid.uniform(ControllerKind::Pi);
        assert_eq!(uniform.label(4), "pi");
        // Its tuning stays: area 2 still has its own kp and sampling.
        assert_eq!(uniform.for_area(1).unwrap().pi.kp, 0.3);
        assert_eq!(uniform.for_area(1).unwrap().sample_period_s, Some(0.1));
    }

    #[test]
    fn area_tables_that_make_no_configuration_are_refused_by_area() {
        let with = |table: serde_json::Value| {
            let mut c = ControllerConfig::default();
            c.area.insert("2".into(), table);
            c
        };
        let e = with(serde_json::json!({"pi": {"kp": "abc"}}))
            .for_area(1)
            .unwrap_err();
        assert_eq!(e.area, 2);
        assert!(
            e.to_string().starts_with("controller.area.2: invalid type"),
            "{e}"
        );
        let e = with(serde_json::json!({"kind": "lqr"}))
            .for_area(1)
            .unwrap_err();
        assert!(e.message.contains("unknown variant `lqr`"), "{e}");
        let e = with(serde_json::json!({"area": {"3": {}}}))
            .for_area(1)
            .unwrap_err();
        assert!(e.message.contains("of its own"), "{e}");
        let e = with(serde_json::json!(3)).for_area(1).unwrap_err();
        assert!(e.message.contains("must be a table"), "{e}");
        // The law builder reports it for that area, and only for it.
        let bad = with(serde_json::json!({"pi": {"kpp": 1}}));
        assert!(matches!(
            build_law(&bad, &model(), 0.01, 1),
            Err(DesignError::AreaOverride(m)) if m.contains("unknown field `kpp`")
        ));
        assert!(build_law(&bad, &model(), 0.01, 0).is_ok());
    }

    #[test]
    fn pi_joins_bumplessly_at_the_applied_command() {
        let config = ControllerConfig {
            kind: ControllerKind::Pi,
            ..Default::default()
        };
        let mut fresh = build_law(&config, &model(), 0.01, 1).unwrap();
        let mut joined = build_law(&config, &model(), 0.01, 1).unwrap();
        let applied = 0.0731;
        joined.align_to(&state(), applied);
        let mu = joined.command(&state());
        assert!((mu - applied).abs() < 1e-12, "{mu} vs {applied}");
        // Without the alignment the law would jump to -kp ACE.
        assert!((fresh.command(&state()) - applied).abs() > 0.05);
    }

    #[test]
    fn gitsmc_joins_on_its_sliding_surface() {
        let mut law = Gitsmc::new(&GitsmcConfig::default(), &model(), 0.01).unwrap();
        law.align_to(&state(), 0.0);
        law.command(&state());
        assert!(law.diagnostic().abs() < 1e-12, "Theta {}", law.diagnostic());
    }

    #[test]
    fn the_gitsmc_linearization_follows_alpha() {
        // Small enough that Theta stays inside the boundary layer, where the law is linear
        // but for its terminal term.
        let x = state() * 1e-6;
        let command_and_linear = |alpha: f64| {
            let config = GitsmcConfig {
                alpha,
                ..Default::default()
            };
            let mut law = Gitsmc::new(&config, &model(), 0.01).unwrap();
            let lin = law.linearization();
            let mu = law.command(&x);
            assert!(law.diagnostic().abs() < config.boundary_layer);
            // The integral starts at 0: the first command is D x.
            let linear =
                lin.map(|l| (&l.d * DMatrix::from_column_slice(STATE_DIM, 1, x.as_slice()))[0]);
            (mu, linear)
        };
        // alpha = 1: the terminal term is linear and the linearization exact.
        let (mu, linear) = command_and_linear(1.0);
        let linear = linear.expect("a linearization at alpha = 1");
        assert!((mu - linear).abs() <= 1e-9 * mu.abs(), "{mu} vs {linear}");
        // alpha = 1.7: the terminal term is of higher order and left out.
        let (mu, linear) = command_and_linear(1.7);
        let linear = linear.expect("a linearization at alpha = 1.7");
        assert!((mu - linear).abs() <= 1e-3 * mu.abs(), "{mu} vs {linear}");
        // alpha < 1: an infinite slope at the origin, no linearization.
        assert_eq!(command_and_linear(0.5).1, None);
    }

    #[test]
    fn frozen_integrators_do_not_move() {
        let config = ControllerConfig {
            kind: ControllerKind::Pi,
            ..Default::default()
        };
        let mut law = build_law(&config, &model(), 0.01, 1).unwrap();
        law.set_frozen(true);
        let a = law.command(&state());
        let b = law.command(&state());
        assert_eq!(a, b);
        law.set_frozen(false);
        law.command(&state());
        assert_ne!(law.command(&state()), b);
    }
}
