//! What a relabeling strategy is: [`Method`] with its modifiers ([`Strategy`]: the zig-zag
//! filter, the blocking obstacle, the goal retries, the passage's width, HER's goals per
//! transition), its names (`FromStr` / `Display` / serde: `ct`, `rp+zigzag-filter`, …), and the
//! sizes the relabeling rules share. What each method does is [`super::relabel`]'s (and
//! [`super::detour`]'s); episodes record the strategy that made them
//! ([`crate::Episode::strategy`]), so this file is below both.

use std::f64::consts::FRAC_PI_2;
use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// Default random retries for the new goal after the first candidate. The authors' code used
/// 1000; on medium with a random policy 100 fit all but 1.7% of the episodes 1000 fit (70.5% vs
/// 72.2% of failed episodes relabeled by `ct`) at about 4× the speed, since an episode that fits
/// no goal pays for every retry. [`Strategy::with_goal_retries`] sets another bound.
pub const GOAL_RETRIES: usize = 100;

/// Half-width of the free block the new goal needs (5×5): relabeling keeps it free, and the
/// blocking obstacle of `+block` stays out of it.
pub const GOAL_BLOCK_HALF: i32 = 2;

/// Random passage: the half-width of the block cleared around each path position (7×7), the
/// default of [`Strategy::rp_clear_half`].
pub const RP_CLEAR_HALF: i32 = 3;

/// The narrowest block that keeps every path position collision-free: the cells within the
/// collision distance (1.5) of a position lie within 2 cells of its nearest cell (5×5).
pub const RP_CLEAR_HALF_MIN: i32 = 2;
/// Default zig-zag threshold: mean angle between successive actions, in radians.
pub const DEFAULT_ZIGZAG_THRESHOLD: f64 = FRAC_PI_2;

/// The relabeling method.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Method {
    /// Store the episode as it is; nothing is relabeled.
    None,
    /// Cutting trajectory: cut/shift, new goal at the end of the path.
    Ct,
    /// Random passage: as `ct`, plus a new workspace with a passage along the path.
    Rp,
    /// Straight line: the straight-line episode from start to goal, when it is feasible.
    Sl,
    /// Bent trajectory (ours, the report's outlook): as `rp`, but a middle section of the path
    /// is replaced by a circular arc of unit steps first (see [`super::detour`]).
    Bend,
    /// Standard HER, goal only (ours, the baseline the report never ran): every transition gets
    /// [`Strategy::her_k`] goals drawn from positions the episode reached later, in the workspace
    /// as flown ([`her_future`]). It relabels transitions, not episodes.
    HerFuture,
}

/// A relabeling strategy: a method with its modifiers: the zig-zag filter (`ct`, `rp`,
/// `bend`) and the blocking obstacle (`rp`, `bend`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Strategy {
    pub method: Method,
    pub zigzag_filter: bool,
    /// `+block`: at least one new obstacle stands across the straight line from the relabeled
    /// start to the relabeled goal, clear of the path ([`detour::block_straight_line`]).
    pub block: bool,
    /// Radians; used when `zigzag_filter` is on.
    pub zigzag_threshold: f64,
    /// Random retries for the new goal after the first candidate (`ct`, `rp`, `bend`).
    pub goal_retries: usize,
    /// `rp`, `bend`: half-width of the block cleared around every path position (3 = the
    /// report's 7×7).
    pub rp_clear_half: i32,
    /// `her-future`: goals drawn per transition (4, as Andrychowicz et al. and SB3).
    pub her_k: usize,
}

/// Every strategy the parser accepts, with its method, zig-zag filter and block modifier.
const TABLE: [(&str, Method, bool, bool); 13] = [
    ("none", Method::None, false, false),
    ("ct", Method::Ct, false, false),
    ("ct+zigzag-filter", Method::Ct, true, false),
    ("rp", Method::Rp, false, false),
    ("rp+zigzag-filter", Method::Rp, true, false),
    ("sl", Method::Sl, false, false),
    ("rp+block", Method::Rp, false, true),
    ("rp+block+zigzag-filter", Method::Rp, true, true),
    ("bend", Method::Bend, false, false),
    ("bend+zigzag-filter", Method::Bend, true, false),
    ("bend+block", Method::Bend, false, true),
    ("bend+block+zigzag-filter", Method::Bend, true, true),
    ("her-future", Method::HerFuture, false, false),
];

/// Goals per transition of `her-future`.
pub const HER_K: usize = 4;

impl Strategy {
    pub const fn new(method: Method, zigzag_filter: bool) -> Strategy {
        Strategy {
            method,
            zigzag_filter,
            block: false,
            zigzag_threshold: DEFAULT_ZIGZAG_THRESHOLD,
            goal_retries: GOAL_RETRIES,
            rp_clear_half: RP_CLEAR_HALF,
            her_k: HER_K,
        }
    }

    /// `rp` with a `2·half + 1` square cleared around every path position instead of 7×7.
    /// Below [`RP_CLEAR_HALF_MIN`] the path itself would collide; callers validate the value
    /// (the actor's config refuses it), and [`relabel`] clamps it up to the minimum.
    pub fn with_rp_clear_half(self, half: i32) -> Strategy {
        Strategy {
            rp_clear_half: half,
            ..self
        }
    }

    pub fn with_goal_retries(self, retries: usize) -> Strategy {
        Strategy {
            goal_retries: retries,
            ..self
        }
    }

    /// Every strategy name the parser accepts.
    pub const NAMES: [&'static str; 13] = {
        let mut out = [""; 13];
        let mut i = 0;
        while i < TABLE.len() {
            out[i] = TABLE[i].0;
            i += 1;
        }
        out
    };

    pub fn with_zigzag_threshold(self, radians: f64) -> Strategy {
        Strategy {
            zigzag_threshold: radians,
            ..self
        }
    }

    /// Whether the strategy relabels whole episodes with [`relabel`] (every method but `none`
    /// and `her-future`).
    pub fn relabels_episodes(&self) -> bool {
        !matches!(self.method, Method::None | Method::HerFuture)
    }

    pub fn name(&self) -> &'static str {
        // Modifiers a method does not use do not change its name.
        let zz =
            self.zigzag_filter && matches!(self.method, Method::Ct | Method::Rp | Method::Bend);
        let block = self.block && matches!(self.method, Method::Rp | Method::Bend);
        TABLE
            .iter()
            .find(|(_, m, z, b)| *m == self.method && *z == zz && *b == block)
            .map(|row| row.0)
            .expect("every method and modifier combination is in TABLE")
    }
}

impl fmt::Display for Strategy {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown strategy {name:?}; valid strategies: {}", Strategy::NAMES.join(", "))]
pub struct UnknownStrategy {
    pub name: String,
}

impl FromStr for Strategy {
    type Err = UnknownStrategy;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let &(_, method, zz, block) =
            TABLE
                .iter()
                .find(|row| row.0 == s)
                .ok_or_else(|| UnknownStrategy {
                    name: s.to_string(),
                })?;
        Ok(Strategy {
            block,
            ..Strategy::new(method, zz)
        })
    }
}

impl Serialize for Strategy {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

impl<'de> Deserialize<'de> for Strategy {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        s.parse().map_err(serde::de::Error::custom)
    }
}
