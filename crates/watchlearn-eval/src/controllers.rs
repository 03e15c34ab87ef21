//! What drives the robot during evaluation, behind one interface: learnt policies, the
//! blind-replay floor, and the scripted oracle (the simulator's ceiling).

use tch::{Device, Kind, Tensor};
use watchlearn_policy::{ActionNormaliser, BcPolicy, BlindReplay};
use watchlearn_sim::env::{CameraView, Env, Obs};

/// Chooses one action per environment from the current observations (batched).
pub trait Controller {
    fn name(&self) -> String;
    fn act(&mut self, envs: &[Env], obs: &[Obs], step: usize) -> Vec<Vec<f64>>;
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

    fn act(&mut self, _envs: &[Env], obs: &[Obs], _step: usize) -> Vec<Vec<f64>> {
        let views: Vec<Tensor> = self
            .view_indices
            .iter()
            .map(|&i| stack_views(obs, i, self.device))
            .collect();
        let actions = self
            .normaliser
            .denormalise(&self.policy.act(&views).to_kind(Kind::Double))
            .to_device(Device::Cpu);
        let dim = self.normaliser.dim();
        let flat = Vec::<f64>::try_from(actions.flatten(0, -1)).expect("f64 actions");
        flat.chunks(dim).map(<[f64]>::to_vec).collect()
    }
}
