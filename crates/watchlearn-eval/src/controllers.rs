//! What drives the robot during evaluation, behind one interface: learnt policies, the
//! blind-replay floor, the scripted oracle (the simulator's ceiling), and ensembles of these.

use tch::{Device, Kind, Tensor};
use watchlearn_policy::{ActionNormaliser, BcPolicy, BlindReplay};
use watchlearn_sim::env::{CameraView, Env, Obs};

/// Chooses one action per environment from the current observations (batched).
pub trait Controller {
    fn name(&self) -> String;
    fn act(&mut self, envs: &[Env], obs: &[Obs], step: usize) -> Vec<Vec<f64>>;
    /// Called once the environments of a batch of trials are reset, before the first `act`.
    fn begin(&mut self, _envs: &mut [Env]) {}
}

/// A controller that sees the robot's camera frames with the robot re-rendered over itself at
/// its measured joints (`watchlearn_overlay::rerender_robot`): the test-time half of the robot
/// overlay, so that a policy trained on overlaid frames is deployed on frames drawn the same
/// way. Each trial's clean plate is taken when its environment is reset.
pub struct RerenderedRobot {
    pub inner: Box<dyn Controller>,
    /// Pixels the robot's mask is grown by (0 in the simulator, whose robot is the renderer's).
    pub grow_px: usize,
    plates: Vec<Vec<watchlearn_overlay::CleanPlate>>,
    painter: watchlearn_overlay::RobotPainter,
}

impl std::fmt::Debug for RerenderedRobot {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RerenderedRobot")
            .field("inner", &self.inner.name())
            .field("grow_px", &self.grow_px)
            .finish()
    }
}

impl RerenderedRobot {
    pub fn new(inner: Box<dyn Controller>, grow_px: usize) -> Self {
        Self {
            inner,
            grow_px,
            plates: Vec::new(),
            painter: watchlearn_overlay::RobotPainter::new(),
        }
    }
}

impl Controller for RerenderedRobot {
    fn name(&self) -> String {
        format!("{} (robot re-rendered)", self.inner.name())
    }

    fn begin(&mut self, envs: &mut [Env]) {
        self.plates = envs
            .iter_mut()
            .map(|env| {
                env.observe_clean_plate()
                    .into_iter()
                    .map(|v| watchlearn_overlay::CleanPlate::full(v.rgb, v.depth_mm))
                    .collect()
            })
            .collect();
        self.inner.begin(envs);
    }

    fn act(&mut self, envs: &[Env], obs: &[Obs], step: usize) -> Vec<Vec<f64>> {
        let seen: Vec<Obs> = obs
            .iter()
            .zip(envs)
            .zip(&self.plates)
            .map(|((o, env), plates)| {
                let mut o = o.clone();
                let Some(q) = o.joints else {
                    return o;
                };
                for ((view, rig), plate) in o.views.iter_mut().zip(env.cameras()).zip(plates) {
                    if let Ok(rgb) = watchlearn_overlay::rerender_robot(
                        &mut self.painter,
                        &view.rgb,
                        &view.depth_mm,
                        plate,
                        &rig.camera,
                        q,
                        o.state.opening,
                        self.grow_px,
                    ) {
                        view.rgb = rgb;
                    }
                }
                o
            })
            .collect();
        self.inner.act(envs, &seen, step)
    }
}

/// The simulator's scripted oracle (it reads the true state).
#[derive(Debug, Default)]
pub struct OracleController;

impl Controller for OracleController {
    fn name(&self) -> String {
        "oracle".into()
    }

    fn act(&mut self, envs: &[Env], _obs: &[Obs], _step: usize) -> Vec<Vec<f64>> {
        envs.iter().map(|e| e.task().oracle_action()).collect()
    }
}

/// The mean demonstration replayed open loop.
#[derive(Debug)]
pub struct BlindController(pub BlindReplay);

impl Controller for BlindController {
    fn name(&self) -> String {
        "blind replay".into()
    }

    fn act(&mut self, envs: &[Env], _obs: &[Obs], step: usize) -> Vec<Vec<f64>> {
        vec![self.0.action(step); envs.len()]
    }
}

/// A behaviour-cloning policy: camera views in the order it was trained on, actions
/// de-normalised to the task's units.
#[derive(Debug)]
pub struct BcController {
    pub policy: BcPolicy,
    pub normaliser: ActionNormaliser,
    /// Indices into `Obs::views` of the policy's views, in its order.
    pub view_indices: Vec<usize>,
    pub device: Device,
    pub label: String,
    /// For a policy that takes the displacement since the start (`BcConfig::odometry`): its
    /// normaliser, fitted on the demonstrations' running sums of actions.
    pub odometry: Option<ActionNormaliser>,
    /// For a policy that takes its position (`BcConfig::position`): its normaliser, fitted on
    /// the demonstrations' positions in the robot frame.
    pub position: Option<ActionNormaliser>,
    /// Each environment's proprioception at step 0 (TCP x, y, z, gripper θ).
    pub starts: Vec<[f64; 4]>,
}

/// One camera's RGB8 image as a uint8 tensor 3×H×W.
pub fn view_rgb(v: &CameraView) -> Tensor {
    Tensor::from_slice(&v.rgb)
        .view([v.height as i64, v.width as i64, 3])
        .permute([2, 0, 1])
}

/// RGB8 views of all environments as one N×3×H×W tensor in [0, 1].
fn stack_views(obs: &[Obs], view: usize, device: Device) -> Tensor {
    let images: Vec<Tensor> = obs.iter().map(|o| view_rgb(&o.views[view])).collect();
    (Tensor::stack(&images, 0).to_kind(Kind::Float) / 255.0).to_device(device)
}

impl Controller for BcController {
    fn name(&self) -> String {
        self.label.clone()
    }

    fn act(&mut self, _envs: &[Env], obs: &[Obs], step: usize) -> Vec<Vec<f64>> {
        let views: Vec<Tensor> = self
            .view_indices
            .iter()
            .map(|&i| stack_views(obs, i, self.device))
            .collect();
        let dim = self.normaliser.dim();
        if step == 0 || self.starts.len() != obs.len() {
            self.starts = obs
                .iter()
                .map(|o| [o.proprio[0], o.proprio[1], o.proprio[2], o.proprio[3]])
                .collect();
        }
        let normalised = |normaliser: &ActionNormaliser, flat: Vec<f64>| {
            normaliser
                .normalise(&Tensor::from_slice(&flat).view([obs.len() as i64, dim as i64]))
                .to_kind(Kind::Float)
        };
        // The actions' order: dx, dy, dz (, dθ) — the proprioception's first four.
        let mut inputs = Vec::new();
        if let Some(normaliser) = &self.odometry {
            let flat: Vec<f64> = obs
                .iter()
                .zip(&self.starts)
                .flat_map(|(o, s)| (0..dim).map(move |k| o.proprio[k] - s[k]))
                .collect();
            inputs.push(normalised(normaliser, flat));
        }
        if let Some(normaliser) = &self.position {
            let flat: Vec<f64> = obs.iter().flat_map(|o| o.proprio[..dim].to_vec()).collect();
            inputs.push(normalised(normaliser, flat));
        }
        let proprio = (!inputs.is_empty()).then(|| Tensor::cat(&inputs, 1).to_device(self.device));
        let actions = self
            .normaliser
            .denormalise(
                &self
                    .policy
                    .act(&views, proprio.as_ref())
                    .to_kind(Kind::Double),
            )
            .to_device(Device::Cpu);
        let flat = Vec::<f64>::try_from(actions.flatten(0, -1)).expect("f64 actions");
        flat.chunks(dim).map(<[f64]>::to_vec).collect()
    }
}

/// Several controllers acting as one: each environment's action is the mean of the members'
/// actions for it. Averaging BC policies trained from different initialisations keeps what
/// they agree on (the demonstrated motion) and damps what each got wrong on its own.
pub struct EnsembleController {
    pub members: Vec<Box<dyn Controller>>,
    pub label: String,
}

impl std::fmt::Debug for EnsembleController {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let members: Vec<String> = self.members.iter().map(|m| m.name()).collect();
        f.debug_struct("EnsembleController")
            .field("members", &members)
            .field("label", &self.label)
            .finish()
    }
}

impl Controller for EnsembleController {
    fn name(&self) -> String {
        self.label.clone()
    }

    fn begin(&mut self, envs: &mut [Env]) {
        for member in &mut self.members {
            member.begin(envs);
        }
    }

    fn act(&mut self, envs: &[Env], obs: &[Obs], step: usize) -> Vec<Vec<f64>> {
        let mut sum: Vec<Vec<f64>> = Vec::new();
        for member in &mut self.members {
            let actions = member.act(envs, obs, step);
            if sum.is_empty() {
                sum = actions;
                continue;
            }
            for (total, action) in sum.iter_mut().zip(&actions) {
                assert_eq!(
                    total.len(),
                    action.len(),
                    "ensemble members' action sizes differ"
                );
                for (t, a) in total.iter_mut().zip(action) {
                    *t += a;
                }
            }
        }
        let k = self.members.len().max(1) as f64;
        for action in &mut sum {
            for a in action.iter_mut() {
                *a /= k;
            }
        }
        sum
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The same action for every environment at every step.
    struct Constant(Vec<f64>);

    impl Controller for Constant {
        fn name(&self) -> String {
            "constant".into()
        }

        fn act(&mut self, envs: &[Env], _obs: &[Obs], _step: usize) -> Vec<Vec<f64>> {
            vec![self.0.clone(); envs.len()]
        }
    }

    #[test]
    fn an_ensemble_acts_with_the_mean_of_its_members() {
        let env = Env::new(Default::default()).expect("default env");
        let mut ensemble = EnsembleController {
            members: vec![
                Box::new(Constant(vec![1.0, -2.0, 0.5])),
                Box::new(Constant(vec![3.0, 2.0, -0.5])),
                Box::new(Constant(vec![-1.0, 3.0, 3.0])),
            ],
            label: "ensemble".into(),
        };
        let envs = [env];
        let actions = ensemble.act(&envs, &[], 0);
        assert_eq!(actions, vec![vec![1.0, 1.0, 1.0]]);
    }
}
