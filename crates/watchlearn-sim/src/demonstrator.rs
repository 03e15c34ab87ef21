//! Who performs a demonstration: the scripted robot oracle (the task's IK waypoints), or a
//! human whose motion looks human — quintic minimum-jerk segments through via-points, a speed
//! that varies ±30 % between demonstrations, short pauses, a slightly different path each
//! time, and ~1 mm of physiological tremor at 8–12 Hz. Both act through the same `Task::step`,
//! so their actions are bounded and executed by the same physics.

use std::collections::VecDeque;

use nalgebra::{Vector3, Vector4};
use rand::{Rng, SeedableRng, rngs::StdRng};
use serde::{Deserialize, Serialize};

use crate::arm::CONTROL_DT;
use crate::task::Task;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DemonstratorKind {
    Oracle,
    Human,
}

/// A quintic from (p0, v0) to (p1, v1) with zero acceleration at both ends over `duration`:
/// with v0 = v1 = 0 it is the minimum-jerk profile; at via-points the velocities carry the
/// motion through without stopping.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Segment {
    p0: Vector4<f64>,
    v0: Vector4<f64>,
    p1: Vector4<f64>,
    v1: Vector4<f64>,
    duration: f64,
}

impl Segment {
    fn hold(p: Vector4<f64>, duration: f64) -> Self {
        Self {
            p0: p,
            v0: Vector4::zeros(),
            p1: p,
            v1: Vector4::zeros(),
            duration,
        }
    }

    fn at(&self, t: f64) -> Vector4<f64> {
        let big_t = self.duration.max(1e-9);
        let s = (t / big_t).clamp(0.0, 1.0);
        let (s2, s3) = (s * s, s * s * s);
        let (s4, s5) = (s3 * s, s3 * s2);
        // Quintic Hermite basis with zero end accelerations.
        let h00 = 1.0 - 10.0 * s3 + 15.0 * s4 - 6.0 * s5;
        let h10 = s - 6.0 * s3 + 8.0 * s4 - 3.0 * s5;
        let h01 = 10.0 * s3 - 15.0 * s4 + 6.0 * s5;
        let h11 = -4.0 * s3 + 7.0 * s4 - 3.0 * s5;
        self.p0 * h00 + self.v0 * (h10 * big_t) + self.p1 * h01 + self.v1 * (h11 * big_t)
    }
}

/// Physiological tremor on one axis: a sinusoid at 8–12 Hz whose amplitude wanders slowly.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Tremor {
    frequency_hz: f64,
    phase: f64,
    amplitude_m: f64,
    wobble_hz: f64,
}

impl Tremor {
    fn draw(rng: &mut impl Rng, amplitude_m: f64) -> Self {
        Self {
            frequency_hz: rng.random_range(8.0..12.0),
            phase: rng.random_range(0.0..std::f64::consts::TAU),
            amplitude_m: amplitude_m * rng.random_range(0.6..1.0),
            wobble_hz: rng.random_range(0.2..0.6),
        }
    }

    fn at(&self, t: f64) -> f64 {
        let tau = std::f64::consts::TAU;
        let envelope = 0.75 + 0.25 * (tau * self.wobble_hz * t + self.phase).sin();
        self.amplitude_m * envelope * (tau * self.frequency_hz * t + self.phase).sin()
    }
}

/// Human motion parameters (all drawn per demonstration from the seed).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HumanMotionConfig {
    /// Mean hand speed of a transfer, m/s, before the per-demo factor.
    pub speed_m_s: f64,
    /// Per-demo speed factor is drawn from 1 ± this.
    pub speed_variation: f64,
    /// Tremor amplitude per axis, metres.
    pub tremor_m: f64,
    /// Largest sideways / upward displacement of the via-point, metres.
    pub path_variation_m: f64,
    /// Pause range, seconds.
    pub pause_s: [f64; 2],
}

impl Default for HumanMotionConfig {
    fn default() -> Self {
        Self {
            speed_m_s: 0.15,
            speed_variation: 0.3,
            tremor_m: 0.001,
            path_variation_m: 0.02,
            pause_s: [0.1, 0.5],
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    /// Executing the plan made at the start.
    Plan,
    /// Placement: the object has left the fingers; lift the hand away.
    Lifting,
    /// A plain displacement of the held object (`translation`), no task strategy.
    Translating,
}

/// A simulated person demonstrating a task.
#[derive(Debug, Clone)]
pub struct HumanDemonstrator {
    config: HumanMotionConfig,
    rng: StdRng,
    segments: VecDeque<Segment>,
    segment_time: f64,
    time: f64,
    speed_factor: f64,
    tremor: [Tremor; 3],
    intended: Vector4<f64>,
    phase: Phase,
}

impl HumanDemonstrator {
    /// Plans a demonstration of `task` from its current state; `seed` draws every variation.
    pub fn new(task: &Task, config: HumanMotionConfig, seed: u64) -> Self {
        let mut rng = StdRng::seed_from_u64(seed ^ 0x005e_ed0f_4a4d);
        let v = config.speed_variation.clamp(0.0, 0.9);
        let speed_factor = rng.random_range(1.0 - v..=1.0 + v);
        let tremor = std::array::from_fn(|_| Tremor::draw(&mut rng, config.tremor_m));
        let state = task.state();
        let start = Vector4::new(
            state.tcp_target.x,
            state.tcp_target.y,
            state.tcp_target.z,
            state.theta,
        );
        let mut demo = Self {
            config,
            rng,
            segments: VecDeque::new(),
            segment_time: 0.0,
            time: 0.0,
            speed_factor,
            tremor,
            intended: start,
            phase: Phase::Plan,
        };
        demo.plan(task, start);
        demo
    }

    fn pause(&mut self) -> f64 {
        let [lo, hi] = self.config.pause_s;
        if hi > lo {
            self.rng.random_range(lo..hi)
        } else {
            lo
        }
    }

    fn duration(&self, distance_m: f64, speed_m_s: f64) -> f64 {
        (distance_m / (speed_m_s * self.speed_factor)).max(0.3)
    }

    /// A transfer from `a` to `b` through a displaced via-point (two quintics that do not stop
    /// at the via-point), then a hold.
    fn transfer(&mut self, a: Vector4<f64>, b: Vector4<f64>) {
        let d = (b - a).xyz();
        let m = self.config.path_variation_m;
        let side = d.cross(&Vector3::z());
        let side = if side.norm() > 1e-9 {
            side.normalize()
        } else {
            Vector3::x()
        };
        let via_xyz = (a.xyz() + b.xyz()) / 2.0
            + side * self.rng.random_range(-m..=m)
            + Vector3::z() * self.rng.random_range(0.0..=m);
        let via = Vector4::new(via_xyz.x, via_xyz.y, via_xyz.z, (a.w + b.w) / 2.0);
        let t1 = self.duration((via - a).xyz().norm(), self.config.speed_m_s);
        let t2 = self.duration((b - via).xyz().norm(), self.config.speed_m_s);
        let v_via = (b - a) / (t1 + t2);
        self.segments.push_back(Segment {
            p0: a,
            v0: Vector4::zeros(),
            p1: via,
            v1: v_via,
            duration: t1,
        });
        self.segments.push_back(Segment {
            p0: via,
            v0: v_via,
            p1: b,
            v1: Vector4::zeros(),
            duration: t2,
        });
    }

    fn move_to(&mut self, a: Vector4<f64>, b: Vector4<f64>, duration: f64) {
        self.segments.push_back(Segment {
            p0: a,
            v0: Vector4::zeros(),
            p1: b,
            v1: Vector4::zeros(),
            duration,
        });
    }

    fn plan(&mut self, task: &Task, start: Vector4<f64>) {
        let reaction = self.rng.random_range(0.0..0.3);
        self.segments.push_back(Segment::hold(start, reaction));
        let m = self.config.path_variation_m / 4.0;
        match task {
            Task::Place(t) => {
                let target = t.config.target_centre();
                let lateral = |rng: &mut StdRng| rng.random_range(-m..=m);
                let above = Vector4::new(
                    target.x + lateral(&mut self.rng),
                    target.y + lateral(&mut self.rng),
                    target.z + 0.06 + self.rng.random_range(0.0..0.04),
                    0.0,
                );
                self.transfer(start, above);
                let pause = self.pause();
                self.segments.push_back(Segment::hold(above, pause));
                // Down to a little below contact: the fingers let go when the object touches.
                let half_thickness = t.config.object_size_m[2] / 2.0;
                let down = Vector4::new(above.x, above.y, target.z + half_thickness - 0.015, 0.0);
                let t_down = self.duration(above.z - down.z, self.config.speed_m_s * 0.5);
                self.move_to(above, down, t_down);
            }
            Task::Pour(t) => {
                let c = &t.config;
                let [tx, ty] = c.tray_centre_m;
                let over = Vector4::new(
                    tx + self.rng.random_range(-m..=m),
                    ty + self.rng.random_range(-m..=m),
                    c.platform_height_m
                        + c.tray_wall_height_m
                        + c.cup_height_m * self.rng.random_range(1.05..1.25),
                    0.0,
                );
                self.transfer(start, over);
                let pause = self.pause();
                self.segments.push_back(Segment::hold(over, pause));
                let tilt = Vector4::new(over.x, over.y, over.z, self.rng.random_range(-2.4..-2.1));
                let t_tilt = 1.6 / self.speed_factor;
                self.move_to(over, tilt, t_tilt);
            }
        }
    }

    /// A person moving the held object by `displacement` (metres, world frame) and holding it
    /// there: the paper's Table 1 experiment ((20, 20, 0) cm). The object is not put down.
    pub fn translation(
        task: &Task,
        displacement: [f64; 3],
        config: HumanMotionConfig,
        seed: u64,
    ) -> Self {
        let mut demo = Self::new(task, config, seed);
        demo.segments.clear();
        demo.phase = Phase::Translating;
        let start = demo.intended;
        let reaction = demo.rng.random_range(0.0..0.3);
        demo.segments.push_back(Segment::hold(start, reaction));
        let [dx, dy, dz] = displacement;
        let end = start + Vector4::new(dx, dy, dz, 0.0);
        demo.transfer(start, end);
        demo.segments.push_back(Segment::hold(end, 0.5));
        demo
    }

    /// Whether the plan has run out (only translations end; task demonstrations run until the
    /// task says done).
    pub fn finished(&self) -> bool {
        self.phase == Phase::Translating
            && self.segments.len() == 1
            && self
                .segments
                .front()
                .is_some_and(|s| self.segment_time >= s.duration)
    }

    /// The action for the current control step.
    pub fn act(&mut self, task: &Task) -> Vec<f64> {
        let state = task.state();
        if self.phase == Phase::Plan && matches!(task, Task::Place(_)) && !state.held {
            // The person feels the object go and takes the hand away.
            self.phase = Phase::Lifting;
            self.segments.clear();
            self.segment_time = 0.0;
            let up = self.intended + Vector4::new(0.0, 0.0, 0.06, 0.0);
            let pause = self.rng.random_range(0.05..0.2);
            self.segments.push_back(Segment::hold(self.intended, pause));
            self.move_to(self.intended, up, 0.8 / self.speed_factor);
        }
        self.time += CONTROL_DT;
        self.segment_time += CONTROL_DT;
        while let Some(segment) = self.segments.front() {
            if self.segment_time <= segment.duration || self.segments.len() == 1 {
                break;
            }
            self.segment_time -= segment.duration;
            self.segments.pop_front();
        }
        if let Some(segment) = self.segments.front() {
            self.intended = segment.at(self.segment_time);
        }
        let tremor = Vector3::from_fn(|i, _| self.tremor[i].at(self.time));
        let target = self.intended.xyz() + tremor;
        let d = target - state.tcp_target;
        let mut action = vec![d.x, d.y, d.z];
        if matches!(task, Task::Pour(_)) {
            action.push(self.intended.w - state.theta);
        }
        action
    }
}

/// Either demonstrator behind one call.
#[derive(Debug, Clone)]
pub enum Demonstrator {
    Oracle,
    Human(Box<HumanDemonstrator>),
}

impl Demonstrator {
    pub fn new(kind: DemonstratorKind, task: &Task, motion: HumanMotionConfig, seed: u64) -> Self {
        match kind {
            DemonstratorKind::Oracle => Self::Oracle,
            DemonstratorKind::Human => {
                Self::Human(Box::new(HumanDemonstrator::new(task, motion, seed)))
            }
        }
    }

    pub fn act(&mut self, task: &Task) -> Vec<f64> {
        match self {
            Self::Oracle => task.oracle_action(),
            Self::Human(h) => h.act(task),
        }
    }

    pub fn finished(&self) -> bool {
        match self {
            Self::Oracle => false,
            Self::Human(h) => h.finished(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quintic_meets_its_boundary_conditions() {
        let s = Segment {
            p0: Vector4::new(0.0, 1.0, 2.0, 0.0),
            v0: Vector4::new(0.1, 0.0, 0.0, 0.0),
            p1: Vector4::new(1.0, 0.0, 2.0, -1.0),
            v1: Vector4::new(0.0, 0.2, 0.0, 0.0),
            duration: 2.0,
        };
        let h = 1e-6;
        assert!((s.at(0.0) - s.p0).norm() < 1e-12);
        assert!((s.at(2.0) - s.p1).norm() < 1e-12);
        let v_start = (s.at(h) - s.at(0.0)) / h;
        let v_end = (s.at(2.0) - s.at(2.0 - h)) / h;
        assert!((v_start - s.v0).norm() < 1e-5, "{v_start}");
        assert!((v_end - s.v1).norm() < 1e-5, "{v_end}");
    }

    #[test]
    fn a_translation_moves_the_hand_by_the_displacement_and_ends() {
        use crate::embodiment::Embodiment;
        use crate::task::{TaskKind, TasksConfig};
        let mut task = Task::reset(
            TaskKind::Place,
            &TasksConfig::default(),
            Embodiment::Human,
            3,
        )
        .unwrap();
        let start = task.state().tcp.translation.vector;
        let mut demo =
            HumanDemonstrator::translation(&task, [0.2, 0.2, 0.0], HumanMotionConfig::default(), 3);
        let mut steps = 0;
        while !demo.finished() {
            let a = demo.act(&task);
            task.step(&a).unwrap();
            steps += 1;
            assert!(steps < 400, "never finished");
        }
        let moved = task.state().tcp.translation.vector - start;
        // Within the tremor (1 mm) and the clamp's lag of the final step.
        assert!(
            (moved - Vector3::new(0.2, 0.2, 0.0)).norm() < 0.005,
            "{moved}"
        );
    }

    #[test]
    fn tremor_stays_within_its_amplitude_at_physiological_frequency() {
        let mut rng = StdRng::seed_from_u64(3);
        let t = Tremor::draw(&mut rng, 0.001);
        assert!((8.0..12.0).contains(&t.frequency_hz));
        let peak = (0..10_000)
            .map(|i| t.at(i as f64 * 1e-3).abs())
            .fold(0.0, f64::max);
        assert!(peak <= 0.001 && peak > 0.0003, "{peak}");
    }
}
