//! The names of the exploration strategies: parts joined by `+`, the
//! recommended combinations by their own names, parsed and printed back.

use std::fmt;
use std::str::FromStr;

use super::{
    DEFAULT_BACKING, DEFAULT_ESCAPE, DEFAULT_LAPSE, DEFAULT_PATIENCE, DEFAULT_SHAPING,
    DEFAULT_TEMPERATURE, Decay, Exploration, Guard,
};

impl fmt::Display for Exploration {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if *self == Exploration::BOLTZMANN {
            return f.write_str("boltzmann");
        }
        let Exploration::Guarded(Guard {
            patience,
            pool,
            lapse,
            decay,
            ties,
            shape,
            backing,
            valued,
            race,
        }) = *self
        else {
            return f.write_str("paper");
        };
        let scale = |p: f64, default: f64| {
            if p == default {
                String::new()
            } else {
                format!(":{p}")
            }
        };
        let backed = backing.map(|b| format!("backed{}", scale(b, DEFAULT_BACKING)));
        let shaped = shape.map(|b| format!("shaped{}", scale(b, DEFAULT_SHAPING)));
        let valued = valued.map(|t| format!("valued{}", scale(t, DEFAULT_TEMPERATURE)));
        let race = race.map(|c| format!("race{}", scale(c, DEFAULT_ESCAPE)));
        // The recommended combinations print by their own names.
        let named = match (patience, pool, lapse, decay, ties) {
            (Some(p), true, None, _, false) => {
                Some(format!("guarded{}", scale(p, DEFAULT_PATIENCE)))
            }
            (None, true, Some(l), Decay::Hyperbolic, false) => {
                Some(format!("watchful{}", scale(l, DEFAULT_LAPSE)))
            }
            (None, true, Some(l), Decay::Exponential, true) => {
                Some(format!("wary{}", scale(l, DEFAULT_LAPSE)))
            }
            _ => None,
        };
        let lapsed = match decay {
            Decay::Hyperbolic => "lapse",
            Decay::Exponential => "fade",
        };
        let parts: Vec<String> = match named {
            Some(named) => vec![Some(named), backed, shaped, valued, race],
            None => vec![
                pool.then(|| "pooled".to_string()),
                patience.map(|p| format!("trust{}", scale(p, DEFAULT_PATIENCE))),
                lapse.map(|l| format!("{lapsed}{}", scale(l, DEFAULT_LAPSE))),
                ties.then(|| "ties".to_string()),
                backed,
                shaped,
                valued,
                race,
            ],
        }
        .into_iter()
        .flatten()
        .collect();
        f.write_str(&parts.join("+"))
    }
}

impl FromStr for Exploration {
    type Err = String;

    /// `paper`, or parts joined by `+`: `pooled`, `trust[:PATIENCE]`,
    /// `lapse[:STEPS]` or `fade[:STEPS]` (the lapse faded exponentially),
    /// `ties` (greedy ties by the prior), `shaped[:BETA]` (initial Q shaped by
    /// the prior), `backed[:EVIDENCE]` (the lapse backed by each state's
    /// evidence; only with a lapse), `valued[:T]` (the prior's draws weighed
    /// by exp((Q - Q0) / T)), `race[:C]` (each episode explores with the
    /// prior or uniformly as a bandit on their costs chooses, a prior
    /// episode escaping to uniform past C times the typical uniform
    /// length); `boltzmann` is `pooled+shaped+valued`;
    /// `guarded[:PATIENCE]` is
    /// `pooled+trust[:PATIENCE]`, `watchful[:STEPS]` is
    /// `pooled+lapse[:STEPS]`, `wary[:STEPS]` is `pooled+fade[:STEPS]+ties`.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if s == "paper" {
            return Ok(Exploration::Paper);
        }
        let usage = || {
            format!(
                "{s:?} is not an exploration: use paper, or pooled, trust[:PATIENCE], lapse[:STEPS], \
                 fade[:STEPS], ties, shaped[:BETA], backed[:EVIDENCE], valued[:T], race[:C], boltzmann, \
                 guarded[:PATIENCE], watchful[:STEPS] or wary[:STEPS] joined by +"
            )
        };
        let mut guard = Guard::NONE;
        for part in s.split('+') {
            let named = parse_part(part).ok_or_else(usage)??;
            guard = guard.join(named).map_err(|field| {
                format!("{s:?}: {part} sets the {field} that another part set otherwise")
            })?;
        }
        if guard.backing.is_some() && guard.lapse.is_none() {
            return Err(format!(
                "{s:?}: backed scales the lapse, so join it to lapse, fade, watchful or wary"
            ));
        }
        let exploration = Exploration::Guarded(guard);
        exploration.validate().map_err(|e| e.to_string())?;
        Ok(exploration)
    }
}

/// The guard one part names, from [`Guard::NONE`]; None if it names no
/// part, an error if its value is not a number.
fn parse_part(part: &str) -> Option<Result<Guard, String>> {
    let (name, value) = match part.split_once(':') {
        Some((name, value)) => match value.parse::<f64>() {
            Ok(value) => (name, Some(value)),
            Err(e) => return Some(Err(format!("{name} {value:?}: {e}"))),
        },
        None => (part, None),
    };
    let patience = || Some(value.unwrap_or(DEFAULT_PATIENCE));
    let lapse = || Some(value.unwrap_or(DEFAULT_LAPSE));
    let mut guard = Guard::NONE;
    match (name, value) {
        ("pooled", None) => guard.pool = true,
        ("ties", None) => guard.ties = true,
        ("shaped", _) => guard.shape = Some(value.unwrap_or(DEFAULT_SHAPING)),
        ("backed", _) => guard.backing = Some(value.unwrap_or(DEFAULT_BACKING)),
        ("valued", _) => guard.valued = Some(value.unwrap_or(DEFAULT_TEMPERATURE)),
        ("race", _) => guard.race = Some(value.unwrap_or(DEFAULT_ESCAPE)),
        ("boltzmann", None) => guard = Guard::BOLTZMANN,
        ("trust", _) => guard.patience = patience(),
        ("lapse", _) => (guard.lapse, guard.decay) = (lapse(), Decay::Hyperbolic),
        ("fade", _) => (guard.lapse, guard.decay) = (lapse(), Decay::Exponential),
        ("guarded", _) => (guard.pool, guard.patience) = (true, patience()),
        ("watchful", _) => {
            (guard.pool, guard.lapse, guard.decay) = (true, lapse(), Decay::Hyperbolic)
        }
        ("wary", _) => {
            (guard.pool, guard.lapse, guard.decay) = (true, lapse(), Decay::Exponential);
            guard.ties = true;
        }
        _ => return None,
    }
    Some(Ok(guard))
}

impl Guard {
    /// The parts of both guards; the name of a setting both give different
    /// values (so that `shaped:2+boltzmann` is refused, not read as
    /// boltzmann's beta).
    fn join(self, other: Guard) -> Result<Guard, &'static str> {
        fn one(
            a: Option<f64>,
            b: Option<f64>,
            field: &'static str,
        ) -> Result<Option<f64>, &'static str> {
            match (a, b) {
                (Some(a), Some(b)) if a != b => Err(field),
                _ => Ok(a.or(b)),
            }
        }
        let (lapse, decay) = match (self.lapse, other.lapse) {
            (Some(_), Some(_)) if (self.lapse, self.decay) != (other.lapse, other.decay) => {
                return Err("lapse");
            }
            (Some(_), _) => (self.lapse, self.decay),
            _ => (other.lapse, other.decay),
        };
        Ok(Guard {
            patience: one(self.patience, other.patience, "patience")?,
            pool: self.pool || other.pool,
            lapse,
            decay,
            ties: self.ties || other.ties,
            shape: one(self.shape, other.shape, "shaping beta")?,
            backing: one(self.backing, other.backing, "backing")?,
            valued: one(self.valued, other.valued, "temperature")?,
            race: one(self.race, other.race, "escape")?,
        })
    }
}
