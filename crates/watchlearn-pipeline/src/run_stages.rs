//! The requests of `run`'s stages. Each holds everything its stage's outputs depend on —
//! config sections, seeds, and the keys of the stages it reads from (never their folders, so
//! that a run moved elsewhere keeps its keys) — and its JSON *is* the stage's cache key
//! ([`crate::stages::StageCache`]). A field added here changes the key, and so re-runs the
//! stage: optional inputs that older runs did not have are left out of the JSON when unset,
//! so those runs keep their keys. (Runs from before session 22 named the data sets' seeds by
//! position; their data stages and everything after them re-run once.)

use serde::Serialize;
use watchlearn_keypoints::KeypointModelConfig;
use watchlearn_keypoints::actions::ActionConfig;
use watchlearn_keypoints::refine::RefineConfig;
use watchlearn_keypoints::track::TrackConfig;
use watchlearn_keypoints::train::TrainConfig;
use watchlearn_policy::{BcConfig, OnlineConfig, RaqConfig, SacConfig};
use watchlearn_sim::demonstrator::HumanMotionConfig;
use watchlearn_sim::env::EnvConfig;
use watchlearn_translate::CycleGanConfig;

use crate::keypoints::FrameMode;
use crate::policy::ImageStream;

/// A stage's request: its name (the record's file name) and, as JSON, its key.
pub trait StageRequest: Serialize {
    fn stage(&self) -> String;
}

macro_rules! named_stage {
    ($($ty:ident => $name:literal),* $(,)?) => {
        $(impl StageRequest for $ty<'_> {
            fn stage(&self) -> String {
                $name.into()
            }
        })*
    };
}

named_stage! {
    Demos => "demos",
    KeypointData => "keypoint-data",
    Table1Demos => "table1-demos",
    KeypointsTrain => "keypoints-train",
    KeypointRefineData => "keypoint-refine-data",
    KeypointsRefineTrain => "keypoints-refine-train",
    KeypointsEval => "keypoints-eval",
    Track => "track",
    TranslateData => "translate-data",
    TranslateTrain => "translate-train",
    TranslateApply => "translate-apply",
    SegmentTrain => "segment-train",
    OverlayApply => "overlay-apply",
    SqilTrain => "sqil-train",
    RaqTrain => "raq-train",
    BcSelect => "bc-select",
    Eval => "eval",
    Compare => "compare",
}

/// Human demonstrations of the task.
#[derive(Debug, Serialize)]
pub struct Demos<'a> {
    pub env: &'a EnvConfig,
    pub human: HumanMotionConfig,
    pub episodes: usize,
    pub seed: u64,
    /// Paired robot frames recorded too (left out of the key when off, so that the keys of
    /// runs made before it stay the same).
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub robot_truth: bool,
    /// `[run] nominal_demos` (left out of the key when 0).
    #[serde(skip_serializing_if = "is_zero")]
    pub nominal: usize,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

/// The first seeds of the keypoint model's labelled images and episodes.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct KeypointDataSeeds {
    pub images: u64,
    pub episodes: u64,
}

/// Labelled images (and episodes) of varied scenes for the keypoint model.
#[derive(Debug, Serialize)]
pub struct KeypointData<'a> {
    pub env: &'a EnvConfig,
    pub human: HumanMotionConfig,
    pub images: usize,
    pub episodes: usize,
    pub seeds: KeypointDataSeeds,
    /// Clean plates rendered with the images (for a segmenter that sees them); left out of
    /// the key when off, so earlier runs' caches hold.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub clean_plates: bool,
}

/// The paper's Table 1 demonstrations (the human moves the object 20 cm, 20 cm, 0): the same
/// inputs as [`Demos`], under their own stage name.
#[derive(Debug, Serialize)]
#[serde(transparent)]
pub struct Table1Demos<'a>(pub Demos<'a>);

/// The heat-map keypoint model.
#[derive(Debug, Serialize)]
pub struct KeypointsTrain<'a> {
    /// Key of [`KeypointData`].
    pub data: &'a str,
    pub model: &'a KeypointModelConfig,
    pub train: &'a TrainConfig,
    pub seed: u64,
    /// SHA-256 of the pre-trained model's weights it starts from, if any.
    pub init: Option<String>,
}

/// Full-resolution labelled images for crop-and-refine's second pass.
#[derive(Debug, Serialize)]
pub struct KeypointRefineData<'a> {
    pub env: &'a EnvConfig,
    pub human: HumanMotionConfig,
    pub images: usize,
    pub seed: u64,
}

/// Crop-and-refine's second model, started from the coarse one.
#[derive(Debug, Serialize)]
pub struct KeypointsRefineTrain<'a> {
    /// Key of [`KeypointRefineData`].
    pub data: &'a str,
    /// Key of [`KeypointsTrain`].
    pub coarse: &'a str,
    pub refine: &'a RefineConfig,
    pub seed: u64,
}

/// Tracking measured against the simulator's truth on the demonstrations (and Table 1's).
#[derive(Debug, Serialize)]
pub struct KeypointsEval<'a> {
    pub model: &'a str,
    pub demos: &'a str,
    pub table1: Option<&'a str>,
    pub camera: &'a str,
    pub track: &'a TrackConfig,
    pub actions: &'a ActionConfig,
    /// Key of [`KeypointsRefineTrain`], when crop-and-refine is on.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub refine: Option<&'a str>,
}

/// Keypoints and actions tracked in every demonstration.
#[derive(Debug, Serialize)]
pub struct Track<'a> {
    pub model: &'a str,
    pub demos: &'a str,
    pub camera: &'a str,
    pub mode: FrameMode,
    pub track: &'a TrackConfig,
    pub actions: &'a ActionConfig,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub refine: Option<&'a str>,
}

/// The first seeds of CycleGAN's unpaired sets and of its paired validation set.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct TranslateDataSeeds {
    pub hand: u64,
    pub robot: u64,
    pub validation: u64,
}

/// Unpaired hand (a/) and robot (b/) images, and paired validation images (val/).
#[derive(Debug, Serialize)]
pub struct TranslateData<'a> {
    pub env: &'a EnvConfig,
    pub states: usize,
    pub val_states: usize,
    pub seeds: TranslateDataSeeds,
}

/// CycleGAN trained, its checkpoint selected on the validation pairs.
#[derive(Debug, Serialize)]
pub struct TranslateTrain<'a> {
    pub data: &'a str,
    pub translate: &'a CycleGanConfig,
    pub size: u32,
    pub seed: u64,
    /// Key of the pre-trained translator it starts from, if any.
    pub init: Option<String>,
}

/// The demonstrations' frames translated into the robot's appearance.
#[derive(Debug, Serialize)]
pub struct TranslateApply<'a> {
    pub model: &'a str,
    pub demos: &'a str,
}

/// The robot overlay's person segmenter trained on the keypoint model's labelled images, its
/// backbone started from the run's keypoint model.
#[derive(Debug, Serialize)]
pub struct SegmentTrain<'a> {
    pub data: &'a str,
    pub segment: &'a watchlearn_keypoints::segment::SegmentConfig,
    pub seed: u64,
    /// Key of [`KeypointsTrain`], whose backbone it starts from.
    pub backbone: &'a str,
}

/// The demonstrations' frames translated by the robot overlay.
#[derive(Debug, Serialize)]
pub struct OverlayApply<'a> {
    /// Key of [`SegmentTrain`], or of the module's segmenter files.
    pub segmenter: &'a str,
    pub demos: &'a str,
    /// Key of [`Track`]: the grasp that poses the robot.
    pub track: &'a str,
    pub camera: &'a str,
    /// The grasp moved onto the person's measured surface before drawing.
    pub aligned: bool,
}

/// What a policy learns from: translated frames and tracked actions of one camera.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct PolicyInputs<'a> {
    /// Key of [`TranslateApply`].
    pub images: &'a str,
    /// Key of [`Track`].
    pub actions: &'a str,
    pub camera: &'a str,
    pub seed: u64,
}

/// One BC seed.
#[derive(Debug, Serialize)]
pub struct BcTrain<'a> {
    pub demos: PolicyInputs<'a>,
    pub bc: &'a BcConfig,
    pub images: ImageStream,
    /// Key of [`TranslateData`] when batch norm is re-estimated on its robot images.
    pub adapt_to: Option<&'a str>,
    pub bc_seed: u64,
    /// Key of [`KeypointsTrain`] when the encoders start from its backbone.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub encoder_init: Option<&'a str>,
}

impl StageRequest for BcTrain<'_> {
    fn stage(&self) -> String {
        format!("bc-train-seed{}", self.bc_seed)
    }
}

/// SQIL on SAC-AE from the demonstrations.
#[derive(Debug, Serialize)]
pub struct SqilTrain<'a> {
    pub demos: PolicyInputs<'a>,
    pub sac: &'a SacConfig,
    pub online: &'a OnlineConfig,
    pub env: &'a EnvConfig,
    pub size: u32,
    pub images: ImageStream,
}

/// The RAQ baseline (no demonstrations: goal images and queries).
#[derive(Debug, Serialize)]
pub struct RaqTrain<'a> {
    pub sac: &'a SacConfig,
    pub online: &'a OnlineConfig,
    pub raq: &'a RaqConfig,
    pub env: &'a EnvConfig,
    pub seed: u64,
    pub size: u32,
}

/// BC's seeds and their ensemble on the validation trials, to choose the one handed on.
#[derive(Debug, Serialize)]
pub struct BcSelect<'a> {
    /// Keys of the [`BcTrain`] stages.
    pub bc: Vec<&'a str>,
    pub ensemble: bool,
    pub offsets: &'a [f64],
    pub trials: usize,
    pub first_seed: u64,
    pub env: &'a EnvConfig,
    /// `[run] rerender_robot` (left out of the key when off).
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub rerender_robot: bool,
}

/// The test table: the blind-replay floor, every BC seed (and their ensemble), SQIL.
#[derive(Debug, Serialize)]
pub struct Eval<'a> {
    pub bc: Vec<&'a str>,
    pub bc_ensemble: bool,
    /// Key of [`SqilTrain`] when it kept an agent to evaluate.
    pub sqil: Option<&'a str>,
    pub offsets: &'a [f64],
    pub trials: usize,
    pub first_seed: u64,
    pub gifs: usize,
    pub env: &'a EnvConfig,
    /// `[run] rerender_robot` (left out of the key when off).
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub rerender_robot: bool,
}

/// The paper's Table 5: SQIL against RAQ on the test trials.
#[derive(Debug, Serialize)]
pub struct Compare<'a> {
    pub sqil: &'a str,
    pub raq: &'a str,
    pub offsets: &'a [f64],
    pub trials: usize,
    pub first_seed: u64,
    pub env: &'a EnvConfig,
}
