//! The IPIV policy as a controller: the IPIV network, the optional vanilla network (backup, or
//! the hybrid's default), an optional Kalman-filter state estimate and the network that acts
//! on it, the LQR of `model-backup`, and a PI-triggered selector
//! — what the evaluation protocol and the policy node both call.

use crate::agent::rail_guard::RailGuard;
use crate::agent::selection::{
    ActionSelector, Alternative, Decision, SelectionConfig, Selector, Used,
};
use crate::agent::sensor_monitor::{SensorMonitor, SensorThresholds};
use crate::agent::Policy;
use crate::control::{KalmanFilter, Lqr};
use crate::env::{Physics, OBS_DIM};
use crate::error::{Error, Result};

/// IPIV network + vanilla network + state estimator + selector.
#[derive(Debug, Clone)]
pub struct PiController {
    ipiv: Policy,
    backup: Option<Policy>,
    filter: Option<KalmanFilter>,
    /// The network that acts on the estimate (None: the IPIV network itself).
    estimate_net: Option<Policy>,
    /// The model-based controller of `model-backup`.
    lqr: Lqr,
    selector: Selector,
    /// On a robot's continuous run: the LQR keeps the cart off its rail's end.
    rail: Option<RailGuard>,
    /// The sensor's word on each reading against its own normal (on the filter's innovations).
    monitor: Option<SensorMonitor>,
}

impl PiController {
    /// Checks that `ipiv` has an interval head, that a mode that needs the vanilla network has
    /// one and that a mode that acts on an estimate has a filter. With a filter, every decision
    /// carries its estimate, whatever the mode.
    pub fn new(
        ipiv: Policy,
        backup: Option<Policy>,
        cfg: SelectionConfig,
        filter: Option<KalmanFilter>,
    ) -> Result<Self> {
        if ipiv.net().kind() != crate::agent::HeadKind::Interval {
            return Err(Error::invalid(
                "ipiv model",
                "not an IPIV network (it has no interval head)",
            ));
        }
        if cfg.mode().needs_backup() && backup.is_none() {
            return Err(Error::invalid(
                "backup model",
                format!("mode {} needs a vanilla network", cfg.mode()),
            ));
        }
        if cfg.mode().needs_estimate() && filter.is_none() {
            return Err(Error::invalid(
                "estimator",
                format!(
                    "mode {} acts on a state estimate, which needs the observation noise model the Kalman filter assumes (kind, σ, warm-up)",
                    cfg.mode()
                ),
            ));
        }
        Ok(Self {
            ipiv,
            backup,
            filter,
            estimate_net: None,
            lqr: Lqr::shipped(),
            selector: Selector::new(cfg)?,
            rail: None,
            monitor: None,
        })
    }

    /// Acts on the estimate with `net` instead of the IPIV network (a checkpoint's companion,
    /// [`crate::agent::Checkpoint::estimate`]); None keeps the IPIV network.
    pub fn with_estimate_net(mut self, net: Option<Policy>) -> Self {
        self.estimate_net = net;
        self
    }

    /// Monitors the sensor against its own normal with `thresholds` (it needs the filter's
    /// innovations: without a filter it says nothing).
    pub fn with_sensor_monitor(mut self, thresholds: SensorThresholds) -> Self {
        self.monitor = Some(SensorMonitor::new(thresholds));
        self
    }

    /// Whether it runs a sensor monitor.
    pub fn has_sensor_monitor(&self) -> bool {
        self.monitor.is_some()
    }

    /// Its sensor monitor, taken out (to go on in the controller that replaces it).
    pub fn take_sensor_monitor(&mut self) -> Option<SensorMonitor> {
        self.monitor.take()
    }

    /// Goes on with `monitor` (what the sensor's normal and verdict were under the controller
    /// it replaces), where it runs a monitor itself.
    pub fn continue_sensor_monitor(&mut self, monitor: Option<SensorMonitor>) {
        if let (Some(m), Some(old)) = (self.monitor.as_mut(), monitor) {
            *m = old;
        }
    }

    /// The normal its sensor monitor learnt, if it runs one and has learnt it.
    pub fn sensor_normal(&self) -> Option<[f64; 4]> {
        self.monitor.as_ref().and_then(SensorMonitor::normal)
    }

    /// Guards the rail's end with `rail` ([`RailGuard`]; None: no guard, as in the lab's
    /// episodes).
    pub fn set_rail(&mut self, rail: Option<RailGuard>) {
        self.rail = rail;
    }

    /// Decides step `step` of the episode on observation `obs`; the flag says whether `obs`
    /// had non-finite components (read as 0 by the networks; the filter predicts them).
    pub fn decide(&mut self, step: u32, obs: &[f32; OBS_DIM]) -> Result<(Decision, bool)> {
        let estimate = self.filter.as_mut().map(|f| f.observe(step, obs));
        let d = self.ipiv.act(obs)?;
        // A missing reading is flagged whatever the intervals say, and so, in the modes that
        // act on the estimate, is one the estimator would not use (frozen, an outlier): a
        // faulty sensor. (The other modes do not depend on a filter, which they may run for
        // the diagnostics alone.)
        let skipped = estimate.map_or(0, |e| e.skipped);
        if crate::agent::selection::forces_flag(
            Some(self.selector.mode()),
            d.invalid_input,
            skipped,
        ) {
            self.selector.force_flag();
        }
        // And no firing is a noise flag where, in those modes, the told-nothing filter takes
        // the sensor for clean: the network doubts the state or the gate a reading within a
        // clean sensor's noise, but the reading is good (a clean or finely quantized sensor:
        // the flag's false alarms). The action is chosen as without it.
        if self.selector.mode().needs_estimate()
            && self.filter.as_ref().is_some_and(|f| f.sensor_clean())
        {
            self.selector.veto();
        }
        let (ipiv, backup, lqr) = (&self.ipiv, &self.backup, &self.lqr);
        let on_estimate = self.estimate_net.as_ref().unwrap_or(ipiv);
        let mut decision = self.selector.select(&d.eval, &mut |alt| match alt {
            Alternative::Vanilla => match backup {
                Some(b) => Ok(b.act(obs)?.eval.q),
                None => Err(Error::invalid("backup model", "missing")),
            },
            Alternative::Estimate => match &estimate {
                Some(e) => Ok(on_estimate.act(&e.state.map(|v| v as f32))?.eval.q),
                None => Err(Error::invalid("estimator", "missing")),
            },
            Alternative::Model => match &estimate {
                Some(e) => {
                    let a = lqr.action(&e.state);
                    Ok(std::array::from_fn(|i| f32::from(u8::from(i == a))))
                }
                None => Err(Error::invalid("estimator", "missing")),
            },
        })?;
        if let (Some(f), Some(e)) = (self.filter.as_mut(), estimate) {
            // The plant flag: the filter's learned model says the plant is not the one the
            // networks trained on, so in the modes that act on the estimate the model-based
            // controller (the LQR on the learned filter's estimate) acts — the networks'
            // actions were learnt on another plant.
            if self.selector.mode().needs_estimate()
                && f.plant_belief().is_some_and(|b| b.departs())
            {
                decision.action = lqr.action(&e.state);
                decision.used = Used::Lqr;
            }
            if self.rail.as_mut().is_some_and(|g| g.acts(&e.state)) {
                decision.action = lqr.action(&e.state);
                decision.used = Used::Rail;
            }
            f.applied(Physics::force(decision.action));
            decision.estimate = Some(e.state);
            decision.estimator_reset = e.reset;
            decision.skipped = e.skipped;
            decision.noise_std = Some(f.noise_std(step));
            decision.innovation = e.innovation;
            decision.residual = Some(e.residual);
            if let Some(m) = self.monitor.as_mut() {
                let unusable = d.invalid_input || e.skipped > 0;
                let plant = f.plant_belief().is_some_and(|b| b.departs());
                decision.sensor = Some(m.update(&e.residual, decision.statistic, unusable, plant));
            }
            decision.plant = f.plant_belief();
        }
        Ok((decision, d.invalid_input))
    }

    /// Step `step` passed without an observation (lost): nothing is decided (the plant holds
    /// the last action); the filter predicts through it.
    pub fn missed(&mut self, step: u32) {
        if let Some(f) = self.filter.as_mut() {
            f.missed(step);
        }
    }

    /// Its filter's next start is near rest ([`crate::control::KalmanFilter::expect_start`]).
    pub fn expect_start(&mut self, std: [f64; 4]) {
        if let Some(f) = self.filter.as_mut() {
            f.expect_start(std);
        }
    }

    /// Starts a new episode: the filter, the selector and the guard afresh, the sensor monitor
    /// too unless `keep_sensor` (a restart that is not the plant's: the sensor is the same one,
    /// and what it has shown since power-on stands).
    pub fn restart(&mut self, keep_sensor: bool) {
        let kept = if keep_sensor {
            self.monitor.take()
        } else {
            None
        };
        self.reset();
        if kept.is_some() {
            self.monitor = kept;
        }
    }

    /// Starts a new episode.
    pub fn reset(&mut self) {
        self.selector.reset();
        if let Some(g) = self.rail.as_mut() {
            g.reset();
        }
        if let Some(m) = self.monitor.as_mut() {
            m.reset();
        }
        if let Some(f) = self.filter.as_mut() {
            f.reset();
        }
    }

    /// The filter, if the controller runs one.
    pub fn filter(&self) -> Option<&KalmanFilter> {
        self.filter.as_ref()
    }

    /// The IPIV network (on the observation) and the network that acts on the estimate.
    pub fn networks(&self) -> (&Policy, &Policy) {
        (&self.ipiv, self.estimate_net.as_ref().unwrap_or(&self.ipiv))
    }

    /// Its selection mode.
    pub fn mode(&self) -> crate::agent::selection::Mode {
        self.selector.mode()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::agent::selection::{Mode, Used};
    use crate::agent::QNetwork;
    use crate::config::{Algo, Config};
    use crate::env::noise::{NoiseKind, NoiseModel};
    use crate::seeding::{stream, Stream};

    fn net(algo: Algo, seed: u64) -> Policy {
        let cfg = Config::for_algo(algo);
        let vars = candle_nn::VarMap::new();
        Policy::new(QNetwork::new(&cfg, &vars, &mut stream(seed, Stream::Init)).unwrap())
    }

    #[test]
    fn the_companion_acts_on_the_estimate_and_the_ipiv_network_on_the_observation() {
        let (ipiv, companion) = (net(Algo::Ipiv, 1), net(Algo::Vanilla, 2));
        let noise = NoiseModel::new(NoiseKind::Uniform, 0.3, 0).unwrap();
        let mut obs_rng = stream(7, Stream::Noise);
        let filter = || Some(KalmanFilter::new(crate::control::Model::Nonlinear, noise));
        let cfg = |mode| SelectionConfig::thesis(mode, f64::MAX).unwrap();
        // `filtered` always acts on the estimate; `none` never does.
        let mut filtered = PiController::new(ipiv.clone(), None, cfg(Mode::Filtered), filter())
            .unwrap()
            .with_estimate_net(Some(companion.clone()));
        let mut plain = PiController::new(ipiv.clone(), None, cfg(Mode::None), filter())
            .unwrap()
            .with_estimate_net(Some(companion.clone()));
        let mut differ = 0;
        for step in 0..200u32 {
            let obs: [f32; 4] =
                std::array::from_fn(|_| rand::Rng::random_range(&mut obs_rng, -0.2f32..0.2));
            let (d, _) = filtered.decide(step, &obs).unwrap();
            let e = d.estimate.unwrap().map(|v| v as f32);
            assert_eq!(d.used, Used::Estimate);
            assert_eq!(d.action, companion.act(&e).unwrap().action, "step {step}");
            differ += usize::from(ipiv.act(&e).unwrap().action != d.action);
            let (p, _) = plain.decide(step, &obs).unwrap();
            assert_eq!(p.action, ipiv.act(&obs).unwrap().action, "step {step}");
        }
        assert!(
            differ > 0,
            "the two networks never disagreed: the test shows nothing"
        );
    }
}
