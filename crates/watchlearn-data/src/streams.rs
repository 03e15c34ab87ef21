//! Which of an episode's images and actions a consumer reads: behaviour cloning, SQIL, the
//! LeRobot export and the command line all name them with these two types.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::{DataError, Episode};

/// Which frames of each camera: the recorded ones, the translated ones, or both.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ImageStream {
    /// The recorded frames (`<camera>/rgb/`).
    Rgb,
    /// The robot-domain frames of `translate apply` (`<camera>/translated/`).
    Translated,
    /// Both, each frame twice with the same action (policies only): the translated frame and
    /// the recorded one. Seeing one motion in two embodiments' appearances, the policy keys on
    /// the scene's geometry rather than on the translator's artefacts (measured: README, "The
    /// whole method").
    #[serde(rename = "translated+rgb")]
    TranslatedAndRgb,
}

impl ImageStream {
    pub const ALL: [ImageStream; 3] = [Self::Rgb, Self::Translated, Self::TranslatedAndRgb];

    pub fn name(self) -> &'static str {
        match self {
            Self::Rgb => "rgb",
            Self::Translated => "translated",
            Self::TranslatedAndRgb => "translated+rgb",
        }
    }

    /// The single streams this one reads, in order.
    pub fn streams(self) -> &'static [ImageStream] {
        match self {
            Self::Rgb => &[Self::Rgb],
            Self::Translated => &[Self::Translated],
            Self::TranslatedAndRgb => &[Self::Translated, Self::Rgb],
        }
    }

    /// The frame folder of a single stream inside a camera's folder; `None` for both.
    pub fn folder(self) -> Option<&'static str> {
        match self {
            Self::Rgb => Some("rgb"),
            Self::Translated => Some("translated"),
            Self::TranslatedAndRgb => None,
        }
    }
}

/// Which actions: those recorded with the episode, or those tracked from keypoints.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ActionStream {
    /// The actions recorded with the episode (the simulated demonstrator's own).
    Truth,
    /// Actions from tracked keypoints (`actions_<camera>.json`, from `keypoints track`).
    Keypoints,
}

impl ActionStream {
    pub const ALL: [ActionStream; 2] = [Self::Truth, Self::Keypoints];

    pub fn name(self) -> &'static str {
        match self {
            Self::Truth => "truth",
            Self::Keypoints => "keypoints",
        }
    }

    /// The episode's actions of this stream; `camera` names the tracked camera.
    pub fn read(self, episode: &Episode, camera: &str) -> Result<Vec<Vec<f64>>, DataError> {
        match self {
            Self::Truth => Ok(episode.recorded_actions()),
            Self::Keypoints => episode.tracked_actions(camera),
        }
    }
}

fn parse<T: Copy>(text: &str, all: &[T], name: impl Fn(T) -> &'static str) -> Result<T, String> {
    all.iter()
        .copied()
        .find(|v| name(*v) == text)
        .ok_or_else(|| {
            let names: Vec<&str> = all.iter().map(|v| name(*v)).collect();
            format!("unknown stream '{text}' (expected {})", names.join(", "))
        })
}

impl FromStr for ImageStream {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        parse(s, &Self::ALL, Self::name)
    }
}

impl FromStr for ActionStream {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        parse(s, &Self::ALL, Self::name)
    }
}

impl fmt::Display for ImageStream {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl fmt::Display for ActionStream {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_parse_back_and_match_their_serialised_form() {
        for s in ImageStream::ALL {
            assert_eq!(s.name().parse::<ImageStream>(), Ok(s));
            assert_eq!(
                serde_json::to_string(&s).unwrap(),
                format!("\"{}\"", s.name())
            );
        }
        for s in ActionStream::ALL {
            assert_eq!(s.name().parse::<ActionStream>(), Ok(s));
            assert_eq!(
                serde_json::to_string(&s).unwrap(),
                format!("\"{}\"", s.name())
            );
        }
        let err = "depth".parse::<ImageStream>().unwrap_err();
        assert!(err.contains("rgb, translated, translated+rgb"), "{err}");
    }
}
