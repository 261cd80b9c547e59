//! Sensor faults beyond white noise, seeded per episode: noise bursts, a bias step, a stuck
//! sensor, dropout, spikes, a quantizing sensor (each on chosen state dimensions), lost
//! observations (the whole observation not published) and a late sensor (the whole
//! observation of some steps ago), from the noise onset (the end of the warm-up) on. One table
//! documents them: [`FaultKind::TABLE`].
//!
//! A fault is written `KIND[:KEY=VALUE[,KEY=VALUE…]]` (the command line's `--fault`, the noise
//! node's `fault` parameter), e.g. `bursts:on=50,off=150` or `stuck:dims=theta+theta_dot`.
//! `on`/`off` are the mean lengths (steps, geometric) of the periods in which the fault is
//! active and inactive, the first active period starting at the onset; without them a fault
//! stays active from the onset on. Its draws come from a stream of their own, so a fault never
//! shifts the white noise: the thesis's uniform noise with `none` is unchanged bit for bit.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::error::{Error, Result};

/// What a fault does while active.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, strum::IntoStaticStr, strum::VariantArray)]
#[strum(serialize_all = "kebab-case")]
pub enum FaultKind {
    /// White noise only (the thesis's setting).
    None,
    /// The white noise is on only during bursts.
    Bursts,
    /// A constant offset added to the observation.
    Bias,
    /// The observation frozen at its value before the fault began.
    Stuck,
    /// The observation lost (NaN) with probability `p` per step.
    Dropout,
    /// A rare large outlier: ±`size` added with probability `p` per step and dimension.
    Spikes,
    /// The whole observation not published, with probability `p` per step: the policy hears
    /// nothing and sends nothing, the simulator holds the last command.
    Lost,
    /// A quantizing sensor: each chosen dimension rounded to a multiple of its resolution
    /// `res` (an encoder's step).
    Quantized,
    /// A late sensor: the observation of `steps` steps ago (1 to [`MAX_LATE`]).
    Late,
    /// A slow bias ramp: `rate` added per active step, so the offset after n steps of the
    /// active period is n·rate (a drifting sensor, which no single step shows).
    Drift,
}

crate::names::named_enum!(FaultKind, "fault", "fault model");

/// A number a fault kind takes (`KEY=VALUE`): its key, its default and its rule, written once.
#[derive(Debug, Clone, Copy)]
pub struct Param {
    pub key: &'static str,
    pub default: f64,
    /// Why `KEY = value` (read as `v`, finite) is refused, or None.
    refuse: fn(value: &str, v: f64) -> Option<String>,
    /// One value, or four joined by `+` (one per dimension), as a quantizing sensor's
    /// resolution.
    per_dim: bool,
}

/// One kind of fault: what it does, the numbers it takes, its schedule and its dimensions.
#[derive(Debug, Clone, Copy)]
pub struct KindRow {
    pub kind: FaultKind,
    /// What it does while active.
    pub what: &'static str,
    /// Its keys with their defaults, as the fault table prints them.
    pub keys: &'static str,
    /// The numbers it takes besides `on` and `off`, in the order its spec writes them.
    pub params: &'static [Param],
    /// Its default schedule (mean active and inactive steps); None: active from the onset.
    pub schedule: Option<(f64, f64)>,
    /// Whether it acts on chosen dimensions (`dims=`) rather than the whole observation.
    pub dims: bool,
}

/// The most numbers a kind takes.
const MAX_PARAMS: usize = 2;

/// A probability per step, `p`, with its default.
const fn probability(default: f64) -> Param {
    Param {
        key: "p",
        default,
        refuse: |value, v| {
            (!(0.0..=1.0).contains(&v))
                .then(|| format!("p = {value} is a probability, outside [0, 1]"))
        },
        per_dim: false,
    }
}

impl FaultKind {
    /// The one table of the fault models: a kind's row is all there is to say of it but what it
    /// does to a reading ([`FaultState::apply`]).
    pub const TABLE: [KindRow; 10] = [
        KindRow {
            kind: Self::None,
            what: "white noise (`--noise`, σ) on every dimension from the onset (thesis Eq. 5.1)",
            keys: "–",
            params: &[],
            schedule: None,
            dims: false,
        },
        KindRow {
            kind: Self::Bursts,
            what: "the white noise only while a burst is active",
            keys: "on=50, off=100, dims",
            params: &[],
            schedule: Some((50.0, 100.0)),
            dims: true,
        },
        KindRow {
            kind: Self::Bias,
            what: "+offset on the chosen dimensions while active (a step at the onset)",
            keys: "offset=0.1, on, off, dims",
            params: &[Param {
                key: "offset",
                default: 0.1,
                refuse: |value, v| {
                    (v.abs() > MAX_SIZE)
                        .then(|| format!("offset = {value} is outside [−{MAX_SIZE}, {MAX_SIZE}]"))
                },
                per_dim: false,
            }],
            schedule: None,
            dims: true,
        },
        KindRow {
            kind: Self::Stuck,
            what: "the chosen dimensions frozen at their last value before each active period",
            keys: "on=20, off=100, dims",
            params: &[],
            schedule: Some((20.0, 100.0)),
            dims: true,
        },
        KindRow {
            kind: Self::Dropout,
            what: "the chosen dimensions NaN with probability p per step while active",
            keys: "p=0.1, on, off, dims",
            params: &[probability(0.1)],
            schedule: None,
            dims: true,
        },
        KindRow {
            kind: Self::Spikes,
            what: "±size added with probability p per step and chosen dimension while active",
            keys: "p=0.02, size=1, on, off, dims",
            params: &[
                probability(0.02),
                Param {
                    key: "size",
                    default: 1.0,
                    refuse: |value, v| {
                        (!(0.0..=MAX_SIZE).contains(&v))
                            .then(|| format!("size = {value} is outside [0, {MAX_SIZE}]"))
                    },
                    per_dim: false,
                },
            ],
            schedule: None,
            dims: true,
        },
        KindRow {
            kind: Self::Lost,
            what: "the whole observation not published with probability p per step while active (the simulator holds the last command; not on a lockstep clock, which would wait for an answer)",
            keys: "p=0.1, on, off",
            params: &[probability(0.1)],
            schedule: None,
            dims: false,
        },
        KindRow {
            kind: Self::Quantized,
            what: "the chosen dimensions rounded to a multiple of `res` (one value, or four joined by +, one per dimension); from the onset, so `--warmup 0` for a sensor that quantizes from power-on",
            keys: "res=0.001, on, off, dims",
            params: &[Param {
                key: "res",
                default: 0.001,
                refuse: |value, v| {
                    (!(MIN_RES..=MAX_SIZE).contains(&v)).then(|| {
                        format!("res = {value:?} is not a resolution in [{MIN_RES:e}, {MAX_SIZE}]")
                    })
                },
                per_dim: true,
            }],
            schedule: None,
            dims: true,
        },
        KindRow {
            kind: Self::Late,
            what: "the observation of `steps` steps ago, noise included (at an episode's start, the oldest there is)",
            keys: "steps=1 (1 to 10), on, off",
            params: &[Param {
                key: "steps",
                default: 1.0,
                refuse: |value, v| {
                    (v.fract() != 0.0 || !(1.0..=f64::from(MAX_LATE)).contains(&v)).then(|| {
                        format!(
                            "steps = {value:?}: a late sensor lags a whole number of steps, 1 to {MAX_LATE}"
                        )
                    })
                },
                per_dim: false,
            }],
            schedule: None,
            dims: false,
        },
        KindRow {
            kind: Self::Drift,
            what: "+n·rate on the chosen dimensions at the n-th step of an active period (a bias ramp from the onset: 0.0005 drifts 0.1 in 200 steps)",
            keys: "rate=0.0005 (at most 0.1 per step, either sign), on, off, dims",
            params: &[Param {
                key: "rate",
                default: 0.0005,
                refuse: |value, v| {
                    (v.abs() > MAX_RATE).then(|| {
                        format!("rate = {value} is outside [−{MAX_RATE}, {MAX_RATE}] per step")
                    })
                },
                per_dim: false,
            }],
            schedule: None,
            dims: true,
        },
    ];

    /// Its row of [`Self::TABLE`].
    pub fn row(self) -> &'static KindRow {
        // the table is in the enum's order (checked by a test), so a kind's row is at its
        // index: no search on the per-step path (`FaultState::apply` reads its numbers)
        (Self::TABLE.get(self as usize))
            .filter(|r| r.kind == self)
            .unwrap_or(&Self::TABLE[0])
    }

    /// Every kind's name, in the table's order, as help texts list them: "none, bursts, …
    /// or drift".
    pub fn list() -> String {
        let names: Vec<&str> = Self::TABLE.iter().map(|r| r.kind.name()).collect();
        match names.split_last() {
            Some((last, rest)) => format!("{} or {last}", rest.join(", ")),
            None => String::new(),
        }
    }
}

/// The largest spike size and bias offset (raw state units, as the noise's σ), and the largest
/// resolution of a quantized sensor.
pub const MAX_SIZE: f64 = 10.0;

/// The fastest drift, per step (raw state units).
pub const MAX_RATE: f64 = 0.1;

/// The most steps a late sensor lags.
pub const MAX_LATE: u32 = 10;

/// The finest resolution of a quantized sensor (finer would overflow the rounding).
pub const MIN_RES: f64 = 1e-9;

/// The state dimensions, as `dims=` names them.
pub const DIM_NAMES: [&str; 4] = ["x", "x_dot", "theta", "theta_dot"];

/// A validated fault model (the fields are private so that every one went through
/// [`Fault::parse`] or [`Fault::none`]).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(into = "String", try_from = "String")]
pub struct Fault {
    kind: FaultKind,
    dims: [bool; 4],
    /// Mean active / inactive period lengths in steps; None: always active from the onset.
    schedule: Option<(f64, f64)>,
    /// The kind's numbers, in its row's order, each per dimension.
    values: [[f64; 4]; MAX_PARAMS],
}

impl Default for Fault {
    fn default() -> Self {
        Self::none()
    }
}

impl std::fmt::Display for Fault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.spec())
    }
}

impl std::str::FromStr for Fault {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        Self::parse(s)
    }
}

/// As text: its spec (`bursts:on=50,off=150`), parsed and checked again when read.
impl From<Fault> for String {
    fn from(f: Fault) -> String {
        f.spec()
    }
}

impl TryFrom<String> for Fault {
    type Error = Error;
    fn try_from(s: String) -> Result<Self> {
        Self::parse(&s)
    }
}

impl Fault {
    /// No fault: the white noise alone.
    pub fn none() -> Self {
        Self::of(FaultKind::None)
    }

    /// A fault of `kind` with its row's defaults.
    fn of(kind: FaultKind) -> Self {
        let row = kind.row();
        let mut values = [[0.0; 4]; MAX_PARAMS];
        for (slot, p) in values.iter_mut().zip(row.params) {
            *slot = [p.default; 4];
        }
        Self {
            kind,
            dims: [true; 4],
            schedule: row.schedule,
            values,
        }
    }

    /// The kind.
    pub fn kind(&self) -> FaultKind {
        self.kind
    }

    /// The value of its number `key` on every dimension (0 for a key its kind does not take).
    fn per_dim(&self, key: &str) -> [f64; 4] {
        let slot = self.kind.row().params.iter().position(|p| p.key == key);
        debug_assert!(slot.is_some(), "{} takes no {key}", self.kind.name());
        slot.map_or([0.0; 4], |j| self.values[j])
    }

    /// The value of its number `key`.
    fn value(&self, key: &str) -> f64 {
        self.per_dim(key)[0]
    }

    /// Whether the white noise reaches dimension `i` at a step where it is on: always,
    /// except that bursts perturb only their chosen dimensions.
    pub fn noise_reaches(&self, i: usize) -> bool {
        self.kind != FaultKind::Bursts || self.dims[i]
    }

    /// Parses `KIND[:KEY=VALUE,…]`, refusing an unknown kind or key, a key the kind does not
    /// take, a duration below one step, a number outside its rule and non-finite numbers,
    /// each by name.
    pub fn parse(spec: &str) -> Result<Self> {
        let (name, rest) = spec.trim().split_once(':').unwrap_or((spec.trim(), ""));
        let kind = name.parse::<FaultKind>()?;
        let row = kind.row();
        let mut f = Self::of(kind);
        let (mut on, mut off) = (None, None);
        for pair in crate::spec::pairs(rest) {
            let (key, value) = pair.map_err(|b| match b {
                crate::spec::Bad::NotPair(item) => {
                    bad(format!("{item:?} is not KEY=VALUE (in {spec:?})"))
                }
                crate::spec::Bad::Twice(key) => bad(format!("{key} is given twice (in {spec:?})")),
            })?;
            if kind == FaultKind::None {
                return Err(bad(format!("fault none takes no parameters (got {key:?})")));
            }
            match key {
                "dims" if !row.dims => {
                    return Err(bad(format!(
                        "{} takes no dims: the whole observation is {}",
                        kind.name(),
                        kind.name()
                    )))
                }
                "dims" => f.dims = parse_dims(value)?,
                "on" | "off" => {
                    let v = finite(key, value)?;
                    if v < 1.0 {
                        return Err(bad(format!(
                            "{key} = {value}: a mean duration is at least 1 step"
                        )));
                    }
                    *if key == "on" { &mut on } else { &mut off } = Some(v);
                }
                _ => {
                    let Some(j) = row.params.iter().position(|p| p.key == key) else {
                        return Err(unknown(row, key));
                    };
                    f.values[j] = read(&row.params[j], value)?;
                }
            }
        }
        f.schedule = match (on, off, f.schedule) {
            (None, None, s) => s,
            (on, off, s) => {
                let (don, doff) = s.unwrap_or((50.0, 100.0));
                Some((on.unwrap_or(don), off.unwrap_or(doff)))
            }
        };
        Ok(f)
    }

    /// The canonical spec (every value spelled out), which [`Fault::parse`] reads back.
    pub fn spec(&self) -> String {
        if self.kind == FaultKind::None {
            return "none".into();
        }
        let row = self.kind.row();
        let mut parts = Vec::new();
        if let Some((on, off)) = self.schedule {
            parts.push(format!("on={on},off={off}"));
        }
        for (p, v) in row.params.iter().zip(&self.values) {
            if p.per_dim && v.iter().any(|&r| r != v[0]) {
                parts.push(format!("{}={}", p.key, v.map(|r| r.to_string()).join("+")));
            } else {
                parts.push(format!("{}={}", p.key, v[0]));
            }
        }
        if self.dims != [true; 4] {
            let names: Vec<&str> = (0..4)
                .filter(|&i| self.dims[i])
                .map(|i| DIM_NAMES[i])
                .collect();
            parts.push(format!("dims={}", names.join("+")));
        }
        if parts.is_empty() {
            self.kind.name().into()
        } else {
            format!("{}:{}", self.kind.name(), parts.join(","))
        }
    }
}

/// One episode of a fault: whether it is active and what a stuck sensor holds.
#[derive(Debug, Clone, PartialEq)]
pub struct FaultState {
    active: bool,
    was_active: bool,
    frozen: Option<[f64; 4]>,
    /// The last observation produced (what a stuck sensor freezes at).
    last: Option<[f64; 4]>,
    /// Whether this step's observation is lost (not published).
    lost: bool,
    /// A late sensor's recent observations as they reach the fault (noise included), newest
    /// last, `steps + 1` of them at most: what it reports. Kept only while the fault is `late`.
    history: std::collections::VecDeque<[f64; 4]>,
    /// A drift's steps into its active period.
    drifted: u32,
}

impl FaultState {
    /// The state at an episode's start.
    pub fn new() -> Self {
        Self {
            active: false,
            was_active: false,
            frozen: None,
            last: None,
            lost: false,
            history: std::collections::VecDeque::new(),
            drifted: 0,
        }
    }

    /// Whether the observation of the step last applied is lost: not to be published at all.
    pub fn lost(&self) -> bool {
        self.lost
    }

    /// Starts step `t`: draws from `rng` whether the fault is active (the first active period
    /// begins at `onset`, the first step the fault may act on). Call before [`Self::apply`].
    pub fn begin_step(&mut self, fault: &Fault, t: u32, onset: u32, rng: &mut ChaCha8Rng) {
        self.was_active = self.active;
        self.active = fault.kind != FaultKind::None
            && t >= onset
            && match fault.schedule {
                None => true,
                Some(_) if t == onset => true,
                Some((on, off)) => {
                    let mean = if self.active { on } else { off };
                    self.active != rng.random_bool((1.0 / mean).clamp(0.0, 1.0))
                }
            };
    }

    /// Applies `fault` to `obs` (step `t`'s observation, white noise already added where
    /// [`Self::noise_on`] said so), drawing from `rng`. Returns the observation and whether
    /// the fault changed it.
    pub fn apply(
        &mut self,
        fault: &Fault,
        obs: [f64; 4],
        rng: &mut ChaCha8Rng,
    ) -> ([f64; 4], bool) {
        let mut out = obs;
        let dims = (0..4).filter(|&i| fault.dims[i]);
        self.lost = false;
        // this step's observation, as it reaches the fault, joins what a late sensor can report
        if fault.kind == FaultKind::Late {
            self.history.push_back(obs);
            while self.history.len() > fault.value("steps") as usize + 1 {
                self.history.pop_front();
            }
        } else {
            self.history.clear(); // another fault now: a late one later starts afresh
        }
        if self.active {
            match fault.kind {
                FaultKind::Bias => {
                    let offset = fault.value("offset");
                    dims.for_each(|i| out[i] += offset)
                }
                FaultKind::Drift => {
                    self.drifted = if self.was_active { self.drifted + 1 } else { 1 };
                    let offset = fault.value("rate") * f64::from(self.drifted);
                    dims.for_each(|i| out[i] += offset)
                }
                FaultKind::Stuck => {
                    if !self.was_active || self.frozen.is_none() {
                        self.frozen = Some(self.last.unwrap_or(obs));
                    }
                    if let Some(z) = self.frozen {
                        dims.for_each(|i| out[i] = z[i]);
                    }
                }
                FaultKind::Dropout => {
                    if rng.random_bool(fault.value("p")) {
                        dims.for_each(|i| out[i] = f64::NAN);
                    }
                }
                FaultKind::Spikes => {
                    let (p, size) = (fault.value("p"), fault.value("size"));
                    for i in dims {
                        if rng.random_bool(p) {
                            out[i] += if rng.random_bool(0.5) { size } else { -size };
                        }
                    }
                }
                FaultKind::Lost => {
                    // Nothing of it is seen; NaN for whoever looks anyway.
                    self.lost = rng.random_bool(fault.value("p"));
                    if self.lost {
                        out = [f64::NAN; 4];
                    }
                }
                FaultKind::Quantized => {
                    let res = fault.per_dim("res");
                    dims.for_each(|i| out[i] = (obs[i] / res[i]).round() * res[i])
                }
                FaultKind::Late => {
                    // the observation `steps` steps ago, or the oldest kept (an episode's start)
                    if let Some(old) = self.history.front() {
                        out = *old;
                    }
                }
                FaultKind::None | FaultKind::Bursts => {}
            }
        } else {
            self.frozen = None;
        }
        if !(self.active && fault.kind == FaultKind::Stuck) {
            self.last = Some(out);
        }
        let changed = out
            .iter()
            .zip(&obs)
            .any(|(a, b)| a.to_bits() != b.to_bits());
        (out, changed)
    }

    /// Forgets the readings a late sensor would report (after a restarted injector's catch-up,
    /// which drew them from no real states): it reports the present until it has a past again.
    pub fn forget_past(&mut self) {
        self.history.clear();
    }

    /// Whether the white noise applies at this step: always, except outside a burst.
    pub fn noise_on(&self, fault: &Fault) -> bool {
        fault.kind != FaultKind::Bursts || self.active
    }
}

impl Default for FaultState {
    fn default() -> Self {
        Self::new()
    }
}

/// A refused fault spec.
fn bad(m: String) -> Error {
    Error::invalid("fault", m)
}

/// A key `row`'s kind does not take, refused naming the ones it takes.
fn unknown(row: &KindRow, key: &str) -> Error {
    let mut keys = vec!["on", "off"];
    if row.dims {
        keys.push("dims");
    }
    keys.extend(row.params.iter().map(|p| p.key));
    bad(format!(
        "unknown parameter {key:?} for {} (it takes {})",
        row.kind.name(),
        keys.join(", ")
    ))
}

/// `key = value` as a finite number.
fn finite(key: &str, value: &str) -> Result<f64> {
    (value.trim().parse::<f64>().ok())
        .filter(|v| v.is_finite())
        .ok_or_else(|| bad(format!("{key} = {value:?} is not a finite number")))
}

/// `p`'s value(s), each kept to its rule: one, or four joined by + for a per-dimension number.
fn read(p: &Param, value: &str) -> Result<[f64; 4]> {
    let parts: Vec<&str> = if p.per_dim {
        value.split('+').map(str::trim).collect()
    } else {
        vec![value]
    };
    if parts.len() != 1 && parts.len() != 4 {
        return Err(bad(format!(
            "{} = {value:?}: one value, or four joined by + (one per dimension: {})",
            p.key,
            DIM_NAMES.join(", ")
        )));
    }
    let mut out = [0.0; 4];
    for (i, part) in parts.iter().enumerate() {
        let v = finite(p.key, part)?;
        if let Some(why) = (p.refuse)(part, v) {
            return Err(bad(why));
        }
        out[i] = v;
    }
    Ok(if parts.len() == 1 { [out[0]; 4] } else { out })
}

/// `dims = x+theta…`: the dimensions a fault acts on.
fn parse_dims(value: &str) -> Result<[bool; 4]> {
    let mut dims = [false; 4];
    for d in value.split('+') {
        let i = DIM_NAMES
            .iter()
            .position(|n| *n == d.trim())
            .ok_or_else(|| {
                bad(format!(
                    "unknown dimension {d:?} in dims (expected {} joined by +)",
                    DIM_NAMES.join(", ")
                ))
            })?;
        dims[i] = true;
    }
    Ok(dims)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::seeding::{stream, Stream};

    fn run(fault: &str, steps: u32) -> Vec<([f64; 4], bool, bool)> {
        let f = Fault::parse(fault).unwrap();
        let mut st = FaultState::new();
        let mut rng = stream(3, Stream::Fault);
        (0..steps)
            .map(|t| {
                let truth = [f64::from(t); 4];
                st.begin_step(&f, t, 10, &mut rng);
                let (o, changed) = st.apply(&f, truth, &mut rng);
                (o, changed, st.active)
            })
            .collect()
    }

    #[test]
    fn every_kind_has_one_row_whose_keys_name_its_numbers_and_defaults() {
        for (i, k) in <FaultKind as strum::VariantArray>::VARIANTS
            .iter()
            .enumerate()
        {
            let rows: Vec<_> = FaultKind::TABLE.iter().filter(|r| r.kind == *k).collect();
            assert_eq!(rows.len(), 1, "{k}");
            assert_eq!(
                FaultKind::TABLE[i].kind,
                *k,
                "the table is in the enum's order"
            );
            assert_eq!(k.row().kind, *k);
            let row = rows[0];
            assert!(row.params.len() <= MAX_PARAMS, "{k}");
            for p in row.params {
                let shown = format!("{}={}", p.key, p.default);
                assert!(
                    row.keys.contains(&shown),
                    "{k}: {shown} not in {:?}",
                    row.keys
                );
                assert!(
                    (p.refuse)("default", p.default).is_none(),
                    "{k}: {} refused",
                    p.key
                );
            }
            assert_eq!(row.keys.contains("dims"), row.dims, "{k}: {:?}", row.keys);
            // its defaults read back from its own spec
            let f = Fault::parse(k.name()).unwrap();
            assert_eq!(Fault::parse(&f.spec()).unwrap(), f, "{k}");
        }
    }

    #[test]
    fn specs_read_back_and_bad_ones_are_refused_by_name() {
        for s in [
            "none",
            "bursts:on=50,off=100",
            "bias:offset=-0.2,dims=theta",
            "stuck:on=20,off=100,dims=x+theta_dot",
            "dropout:p=0.3",
            "spikes:p=0.05,size=2",
            "dropout:on=5,off=10,p=1",
            "lost:p=0.2",
            "lost:on=30,off=60,p=0.5",
            "quantized:res=0.001",
            "quantized:res=0.001+0.01+0.0015+0.01",
            "quantized:res=0.5,dims=theta",
            "late:steps=3",
            "late:on=10,off=20,steps=2",
        ] {
            let f = Fault::parse(s).unwrap();
            assert_eq!(Fault::parse(&f.spec()).unwrap(), f, "{s} → {}", f.spec());
        }
        assert_eq!(
            Fault::parse("bursts").unwrap().spec(),
            "bursts:on=50,off=100"
        );
        for (bad, says) in [
            ("pink", "unknown fault model \"pink\""),
            ("bursts:on=-5", "at least 1 step"),
            ("bursts:off=0", "at least 1 step"),
            ("dropout:p=1.5", "outside [0, 1]"),
            ("spikes:p=-0.1", "outside [0, 1]"),
            ("spikes:size=NaN", "not a finite number"),
            ("spikes:size=1e300", "outside [0, 10]"),
            ("bias:offset=-11", "outside [−10, 10]"),
            ("bias:offset=1e308", "offset = 1e308 is outside"),
            ("dropout:p=0.2,p=0.3", "p is given twice"),
            ("bursts:on=20,off=5,on=30", "on is given twice"),
            ("stuck:dims=x,dims=theta", "dims is given twice"),
            ("bias:gain=2", "unknown parameter \"gain\" for bias"),
            ("stuck:p=0.1", "unknown parameter \"p\" for stuck"),
            ("bias:dims=y", "unknown dimension \"y\""),
            ("bias:offset", "not KEY=VALUE"),
            ("none:on=3", "takes no parameters"),
            ("lost:dims=theta", "lost takes no dims"),
            ("lost:p=2", "outside [0, 1]"),
            (
                "lost:size=1",
                "unknown parameter \"size\" for lost (it takes on, off, p)",
            ),
            ("quantized:res=0", "not a resolution in [1e-9, 10]"),
            ("quantized:res=-0.1", "not a resolution in [1e-9, 10]"),
            ("quantized:res=1e-310", "not a resolution"),
            ("quantized:res=NaN", "res = \"NaN\" is not a finite number"),
            ("quantized:res=1e9", "not a resolution"),
            ("quantized:res=0.1+0.2", "one value, or four joined by +"),
            ("quantized:p=0.1", "unknown parameter \"p\" for quantized"),
            ("late:steps=0", "1 to 10"),
            ("late:steps=11", "1 to 10"),
            ("late:steps=1.5", "whole number of steps"),
            ("late:steps=-1", "whole number of steps"),
            ("late:dims=x", "late takes no dims"),
            (
                "late:res=1",
                "unknown parameter \"res\" for late (it takes on, off, steps)",
            ),
        ] {
            let e = Fault::parse(bad).unwrap_err().to_string();
            assert!(e.contains("fault") && e.contains(says), "{bad}: {e}");
        }
    }

    #[test]
    fn a_quantized_sensor_rounds_to_its_resolution_and_a_late_one_reports_the_past() {
        let f = Fault::parse("quantized:res=0.25+1+0.5+2").unwrap();
        let mut st = FaultState::new();
        let mut rng = stream(3, Stream::Fault);
        st.begin_step(&f, 0, 0, &mut rng);
        let (o, changed) = st.apply(&f, [0.3, 1.6, -0.74, 5.0], &mut rng);
        assert_eq!(o, [0.25, 2.0, -0.5, 6.0]);
        assert!(changed);
        // a reading on the grid is not corrupted
        st.begin_step(&f, 1, 0, &mut rng);
        assert_eq!(
            st.apply(&f, [0.5, 1.0, 0.5, 2.0], &mut rng),
            ([0.5, 1.0, 0.5, 2.0], false)
        );
        // late by 3 from the onset at step 10: the observation of step t − 3 (all of it)
        let r = run("late:steps=3", 20);
        for (t, (o, c, _)) in r.iter().enumerate() {
            let expected = if t >= 10 { t - 3 } else { t };
            assert_eq!(*o, [expected as f64; 4], "step {t}");
            assert_eq!(*c, t >= 10, "step {t}");
        }
        // switched to another fault and back: nothing stale from before the switch
        let (late, none) = (Fault::parse("late:steps=2").unwrap(), Fault::none());
        let mut st = FaultState::new();
        for (t, f) in [(0, &late), (1, &late), (2, &late), (3, &none), (4, &late)] {
            st.begin_step(f, t, 0, &mut rng);
            let (o, _) = st.apply(f, [f64::from(t); 4], &mut rng);
            if t == 4 {
                assert_eq!(
                    o, [4.0; 4],
                    "a late sensor switched on again reports the present"
                );
            }
        }
        // at an episode's start, the oldest there is
        let f = Fault::parse("late:steps=3").unwrap();
        let mut st = FaultState::new();
        st.begin_step(&f, 0, 0, &mut rng);
        assert_eq!(st.apply(&f, [7.0; 4], &mut rng).0, [7.0; 4]);
        st.begin_step(&f, 1, 0, &mut rng);
        assert_eq!(st.apply(&f, [8.0; 4], &mut rng).0, [7.0; 4]);
    }

    #[test]
    fn nothing_changes_before_the_onset_and_bias_is_a_step_there() {
        let r = run("bias:offset=0.5,dims=theta", 30);
        assert!(r[..10]
            .iter()
            .enumerate()
            .all(|(t, (o, c, _))| !c && *o == [t as f64; 4]));
        for (t, (o, c, _)) in r.iter().enumerate().skip(10) {
            assert!(*c && o[2] == t as f64 + 0.5 && o[0] == t as f64, "{t}");
        }
    }

    /// A drift ramps from the onset, n·rate at its n-th step, on its dimensions only; its spec
    /// reads back, and a rate beyond the limit is refused by name.
    #[test]
    fn a_drift_ramps_from_the_onset_and_a_bad_rate_is_refused() {
        let r = run("drift:rate=0.01,dims=theta", 30);
        assert!(r[..10].iter().all(|(_, c, _)| !c));
        for (t, (o, c, _)) in r.iter().enumerate().skip(10) {
            let want = t as f64 + 0.01 * (t as f64 - 9.0);
            assert!(
                *c && (o[2] - want).abs() < 1e-12 && o[0] == t as f64,
                "{t}: {o:?}"
            );
        }
        let f = Fault::parse("drift:rate=-0.0005").unwrap();
        assert_eq!(Fault::parse(&f.spec()).unwrap(), f);
        for bad in ["drift:rate=0.5", "drift:rate=nan", "drift:offset=1"] {
            let e = Fault::parse(bad).unwrap_err().to_string();
            assert!(e.contains("rate") || e.contains("offset"), "{bad}: {e}");
        }
        assert!(FaultKind::list().split([',', ' ']).any(|w| w == "drift"));
    }

    #[test]
    fn a_stuck_sensor_holds_its_last_value_and_recovers() {
        let r = run("stuck:on=5,off=5", 400);
        assert_eq!(r[10].0, [9.0; 4], "frozen at the value before the onset");
        let mut frozen_runs = 0;
        for t in 11..400 {
            let (o, _, active) = r[t];
            if active {
                assert_eq!(o, r[t - 1].0, "t = {t}: a stuck value does not move");
            } else {
                assert_eq!(o, [t as f64; 4], "t = {t}: recovered");
            }
            frozen_runs += usize::from(active && !r[t - 1].2);
        }
        assert!(
            frozen_runs > 10,
            "the sensor froze again and again: {frozen_runs}"
        );
    }

    #[test]
    fn burst_and_dropout_rates_follow_their_parameters() {
        let r = run("bursts:on=20,off=60", 100_000);
        let active = r.iter().filter(|x| x.2).count() as f64 / r.len() as f64;
        assert!((active - 0.25).abs() < 0.03, "active share {active}");
        let d = run("dropout:p=0.2,dims=x_dot", 50_000);
        let lost = d.iter().filter(|x| x.0[1].is_nan()).count() as f64 / 50_000.0;
        assert!((lost - 0.2).abs() < 0.01, "lost {lost}");
        assert!(d.iter().all(|x| x.0[0].is_finite() && x.0[2].is_finite()));
        let mut st = FaultState::new();
        let mut rng = stream(3, Stream::Fault);
        let f = Fault::parse("lost:p=0.3").unwrap();
        let mut lost = 0;
        for t in 0..50_000 {
            st.begin_step(&f, t, 10, &mut rng);
            let (o, changed) = st.apply(&f, [1.0; 4], &mut rng);
            assert_eq!(st.lost(), t >= 10 && o[0].is_nan(), "t = {t}");
            assert_eq!(changed, st.lost(), "t = {t}");
            assert!(st.lost() || o == [1.0; 4], "t = {t}: {o:?}");
            lost += u32::from(st.lost());
        }
        let share = f64::from(lost) / 49_990.0;
        assert!((share - 0.3).abs() < 0.01, "lost {share}");
        let s = run("spikes:p=0.01,size=3", 50_000);
        let spikes = s.iter().filter(|x| x.1).count() as f64 / 50_000.0;
        // at least one of four dimensions spikes: 1 − 0.99⁴
        assert!((spikes - 0.0394).abs() < 0.004, "{spikes}");
        assert!(s.iter().enumerate().all(|(t, x)| x
            .0
            .iter()
            .all(|v| [0.0, 3.0, -3.0].contains(&(v - t as f64)))));
    }
}
