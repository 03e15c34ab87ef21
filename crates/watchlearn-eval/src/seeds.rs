//! The evaluation protocol's seed blocks (`docs/evaluation.md`): every random stream that
//! makes an episode or a scene draws its seeds from a block of its own, so that no test trial
//! shares a start with anything a setting was chosen on, and no two data sets share scenes.
//!
//! Block `k` starts at `k · 10⁷` and holds 10⁶ seeds, so any two blocks lie at least 9 · 10⁶
//! apart. Block 0 is the seeds used before the protocol (experiment scripts, the shipped
//! modules' training scenes, seeds 0…999 999): nothing measured under the protocol draws
//! from it. Test and validation trials do not depend on the run's root seed — every run and
//! every policy is measured on the same trials — while the data sets do: a run with root seed
//! `r` takes, per task, its own 10 000-seed stretch of each data block.

use std::ops::Range;

use serde::{Deserialize, Serialize};
use watchlearn_sim::task::TaskKind;

/// Distance between the starts of two consecutive blocks.
pub const BLOCK_SPACING: u64 = 10_000_000;
/// Seeds in one block.
pub const BLOCK_SIZE: u64 = 1_000_000;
/// Seeds per (root seed, task) within a data block.
pub const STRETCH: u64 = 10_000;
/// Root seeds a run may use: each takes two stretches (one per task) of every data block.
pub const MAX_ROOT_SEED: u64 = BLOCK_SIZE / (2 * STRETCH) - 1;

/// One random stream of the protocol.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SeedBlock {
    /// Seeds used before the protocol: experiment scripts and the shipped modules' scenes.
    Legacy,
    /// Evaluation trials that tables report; never used to choose anything.
    Test,
    /// Evaluation trials that choose: checkpoints, BC seeds, agents kept, config values.
    Validation,
    /// The human demonstrations a policy learns from.
    Demonstrations,
    /// Labelled images of the keypoint model's training set.
    KeypointImages,
    /// Labelled episodes added to the keypoint training set.
    KeypointEpisodes,
    /// The paper's Table 1 demonstrations (a known 20 / 20 / 0 cm move).
    Table1,
    /// CycleGAN's unpaired set A (the human hand).
    TranslateA,
    /// CycleGAN's unpaired set B (the robot).
    TranslateB,
    /// Paired states that select the CycleGAN checkpoint.
    TranslateValidation,
    /// Episodes an online learner (SQIL, RAQ) trains in.
    OnlineTraining,
    /// RAQ's goal images (the oracle's successful final frames).
    RaqGoals,
}

/// A request outside the protocol's blocks.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SeedError {
    #[error(
        "root seed {0} is outside the protocol's blocks: a run's --seed must be at most {MAX_ROOT_SEED} (docs/evaluation.md)"
    )]
    RootSeed(u64),
    #[error("{count} seeds of the {block:?} block from {offset} overrun it ({limit} available)")]
    Overrun {
        block: SeedBlock,
        offset: u64,
        count: u64,
        limit: u64,
    },
}

impl SeedBlock {
    pub const ALL: [SeedBlock; 12] = [
        Self::Legacy,
        Self::Test,
        Self::Validation,
        Self::Demonstrations,
        Self::KeypointImages,
        Self::KeypointEpisodes,
        Self::Table1,
        Self::TranslateA,
        Self::TranslateB,
        Self::TranslateValidation,
        Self::OnlineTraining,
        Self::RaqGoals,
    ];

    /// The block's position (declaration order, as in `ALL`); its seeds start at
    /// `index · BLOCK_SPACING`.
    pub const fn index(self) -> u64 {
        self as u64
    }

    /// First seed of the block.
    pub const fn start(self) -> u64 {
        self.index() * BLOCK_SPACING
    }

    /// Whether the block's seeds are the same for every run (trials) or per root seed and
    /// task (data sets).
    pub fn shared_by_runs(self) -> bool {
        matches!(self, Self::Legacy | Self::Test | Self::Validation)
    }

    /// `count` trial seeds of a shared block (test, validation), from its start.
    pub fn trials(self, count: usize) -> Result<Range<u64>, SeedError> {
        self.range(0, count as u64, BLOCK_SIZE)
    }

    /// `count` seeds of a data block for root seed `root` and `task`.
    pub fn for_run(self, root: u64, task: TaskKind, count: usize) -> Result<Range<u64>, SeedError> {
        if root > MAX_ROOT_SEED {
            return Err(SeedError::RootSeed(root));
        }
        let task_index = TaskKind::ALL
            .iter()
            .position(|t| *t == task)
            .expect("in ALL") as u64;
        self.range((2 * root + task_index) * STRETCH, count as u64, STRETCH)
    }

    fn range(self, offset: u64, count: u64, limit: u64) -> Result<Range<u64>, SeedError> {
        if count > limit {
            return Err(SeedError::Overrun {
                block: self,
                offset,
                count,
                limit,
            });
        }
        let first = self.start() + offset;
        Ok(first..first + count)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blocks_are_numbered_in_order() {
        for (i, block) in SeedBlock::ALL.iter().enumerate() {
            assert_eq!(block.index(), i as u64);
        }
    }

    #[test]
    fn every_stream_of_every_run_is_disjoint_and_far_from_other_blocks() {
        // All ranges a run can ask for, at their largest, for the extreme root seeds.
        let mut ranges: Vec<(SeedBlock, u64, Range<u64>)> = Vec::new();
        for block in SeedBlock::ALL {
            if block.shared_by_runs() {
                ranges.push((block, 0, block.trials(BLOCK_SIZE as usize).unwrap()));
                continue;
            }
            for root in [0, 1, 2, MAX_ROOT_SEED] {
                for task in TaskKind::ALL {
                    ranges.push((
                        block,
                        root,
                        block.for_run(root, task, STRETCH as usize).unwrap(),
                    ));
                }
            }
        }
        for (i, (b1, r1, a)) in ranges.iter().enumerate() {
            for (b2, r2, b) in &ranges[i + 1..] {
                assert!(
                    a.end <= b.start || b.end <= a.start,
                    "{b1:?} (root {r1}) {a:?} overlaps {b2:?} (root {r2}) {b:?}"
                );
                if b1 != b2 {
                    let gap = if a.end <= b.start {
                        b.start - a.end
                    } else {
                        a.start - b.end
                    };
                    assert!(gap >= 1_000_000, "{b1:?} and {b2:?} only {gap} apart");
                }
            }
        }
        assert_eq!(SeedBlock::Legacy.trials(1000).unwrap(), 0..1000);
        assert_eq!(SeedBlock::Test.trials(100).unwrap(), 10_000_000..10_000_100);
    }

    #[test]
    fn requests_beyond_a_block_are_refused() {
        assert_eq!(
            SeedBlock::Demonstrations.for_run(MAX_ROOT_SEED + 1, TaskKind::Place, 1),
            Err(SeedError::RootSeed(MAX_ROOT_SEED + 1))
        );
        let err = SeedBlock::KeypointImages
            .for_run(0, TaskKind::Pour, STRETCH as usize + 1)
            .unwrap_err();
        assert!(err.to_string().contains("overrun"), "{err}");
        assert!(SeedBlock::Test.trials(BLOCK_SIZE as usize + 1).is_err());
    }
}
