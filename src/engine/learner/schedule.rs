//! Per-episode annealing of epsilon and the learning rate.

use serde::{Deserialize, Serialize};

use super::LearnerError;

/// A value as a function of the episode index (0-based).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Schedule {
    Constant(f64),
    /// `start * decay^episode`, never below `floor`.
    Exponential {
        start: f64,
        decay: f64,
        floor: f64,
    },
    /// From `start` to `end` over `episodes` episodes, then `end`.
    Linear {
        start: f64,
        end: f64,
        episodes: u32,
    },
}

impl Schedule {
    /// Anneals from `start` by a constant factor per episode so that the value
    /// reaches `start * fraction` after `episodes` episodes.
    pub fn exponential_reaching(start: f64, fraction: f64, episodes: usize) -> Schedule {
        let decay = fraction.powf(1.0 / episodes.max(1) as f64);
        Schedule::Exponential {
            start,
            decay,
            floor: 0.0,
        }
    }

    #[inline]
    pub fn at(&self, episode: usize) -> f64 {
        match *self {
            Schedule::Constant(v) => v,
            Schedule::Exponential {
                start,
                decay,
                floor,
            } => (start * decay.powi(episode.min(i32::MAX as usize) as i32)).max(floor),
            Schedule::Linear {
                start,
                end,
                episodes,
            } => {
                if episodes == 0 || episode >= episodes as usize {
                    end
                } else {
                    start + (end - start) * episode as f64 / f64::from(episodes)
                }
            }
        }
    }

    /// Every value the schedule can take must lie in [0, 1].
    pub fn validate(&self, name: &'static str) -> Result<(), LearnerError> {
        let in_unit = |v: f64| (0.0..=1.0).contains(&v);
        let ok = match *self {
            Schedule::Constant(v) => in_unit(v),
            Schedule::Exponential {
                start,
                decay,
                floor,
            } => in_unit(start) && in_unit(decay) && in_unit(floor),
            Schedule::Linear { start, end, .. } => in_unit(start) && in_unit(end),
        };
        if ok {
            Ok(())
        } else {
            Err(LearnerError::InvalidSchedule {
                name,
                schedule: *self,
            })
        }
    }
}

impl std::str::FromStr for Schedule {
    type Err = String;

    /// `0.1` or `const:0.1`; `exp:START,DECAY[,FLOOR]`; `linear:START,END,EPISODES`.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let (kind, args) = s.split_once(':').unwrap_or(("const", s));
        let numbers = args
            .split(',')
            .map(|v| v.trim().parse::<f64>().map_err(|e| format!("{v:?}: {e}")))
            .collect::<Result<Vec<f64>, String>>()?;
        match (kind, numbers.as_slice()) {
            ("const", [v]) => Ok(Schedule::Constant(*v)),
            ("exp", [start, decay]) => Ok(Schedule::Exponential {
                start: *start,
                decay: *decay,
                floor: 0.0,
            }),
            ("exp", [start, decay, floor]) => Ok(Schedule::Exponential {
                start: *start,
                decay: *decay,
                floor: *floor,
            }),
            ("linear", [start, end, episodes]) if episodes.fract() == 0.0 && *episodes >= 0.0 => {
                Ok(Schedule::Linear {
                    start: *start,
                    end: *end,
                    episodes: *episodes as u32,
                })
            }
            _ => Err(format!(
                "{s:?} is not a schedule: use VALUE, const:VALUE, exp:START,DECAY[,FLOOR] or linear:START,END,EPISODES"
            )),
        }
    }
}
