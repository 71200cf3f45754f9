//! Pose and shape of the articulated hand: documented types, JSON, named poses and a sampler.
//!
//! Angles are radians. Every joint angle turns about an axis of the joint's rest frame (the rig's
//! `dof_axis`), so a pose means the same thing on any template whose rig follows the same frame
//! convention. Signs: flexion is positive toward the palm; `mcp_spread` is positive toward the
//! thumb (radial); `thumb_cmc_abduct` is positive away from the palm (palmar abduction);
//! `thumb_cmc_roll` is positive when the thumb pad turns toward the fingers (opposition).
//!
//! ```json
//! { "global": [0.0, 0.0, 0.0],
//!   "thumb": { "cmc_flex": 0.3, "cmc_abduct": 0.2, "cmc_roll": 0.0, "mcp_flex": 0.2, "ip_flex": 0.3 },
//!   "index": { "mcp_flex": 1.2, "mcp_spread": 0.0, "pip_flex": 1.4, "dip_flex": 0.9 },
//!   "middle": { ... }, "ring": { ... }, "little": { ... } }
//! ```
//! Missing fields are zero (the open rest pose); unknown fields are an error.

use serde::{Deserialize, Serialize};

use crate::cpu::Rng;
use crate::error::{Error, Result};
use crate::hand::rig::{Dof, DOF_NAMES};

/// One of the four fingers: MCP flexion and spread, PIP and DIP flexion.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FingerPose {
    pub mcp_flex: f32,
    pub mcp_spread: f32,
    pub pip_flex: f32,
    pub dip_flex: f32,
}

/// The thumb: CMC (saddle joint: flexion, abduction and its coupled axial roll), MCP and IP
/// flexion.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ThumbPose {
    pub cmc_flex: f32,
    pub cmc_abduct: f32,
    pub cmc_roll: f32,
    pub mcp_flex: f32,
    pub ip_flex: f32,
}

/// A hand pose: a global rotation about the wrist plus 21 anatomical joint angles.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HandPose {
    /// Axis-angle rotation of the whole hand about the wrist, in the template frame (radians).
    pub global: [f32; 3],
    pub thumb: ThumbPose,
    pub index: FingerPose,
    pub middle: FingerPose,
    pub ring: FingerPose,
    pub little: FingerPose,
}

/// The named poses of [`HandPose::named`]: counting one to five (`point`, `victory`, `three`,
/// `four`, `open`/`spread`), signs, grasps and pinches, the relaxed and the flat hand.
pub const NAMED_POSES: [&str; 19] = [
    "open",
    "relaxed",
    "fist",
    "pinch",
    "point",
    "ok",
    "thumbs-up",
    "victory",
    "spread",
    "three",
    "four",
    "call",
    "rock",
    "grasp",
    "sphere",
    "tripod",
    "key",
    "flat",
    "hook",
];

/// How often [`HandPose::natural`] draws each named pose (the rest of the mass, [`DEFAULT_SYNERGY_RATE`],
/// goes to the synergy sampler). Relaxed and grasping hands are what photos show most.
pub const GESTURE_WEIGHTS: [(&str, f32); 19] = [
    ("open", 1.0),
    ("relaxed", 2.5),
    ("fist", 1.5),
    ("pinch", 1.5),
    ("point", 1.5),
    ("ok", 1.0),
    ("thumbs-up", 1.0),
    ("victory", 1.0),
    ("spread", 1.0),
    ("three", 0.7),
    ("four", 0.6),
    ("call", 0.5),
    ("rock", 0.5),
    ("grasp", 1.5),
    ("sphere", 1.0),
    ("tripod", 1.0),
    ("key", 0.6),
    ("flat", 0.8),
    ("hook", 0.5),
];

/// Default share of [`HandPose::natural`]'s poses drawn by the synergy sampler
/// ([`HandPose::random`]) instead of from the gesture library.
pub const DEFAULT_SYNERGY_RATE: f64 = 0.45;

fn thumb(cmc_flex: f32, cmc_abduct: f32, cmc_roll: f32, mcp_flex: f32, ip_flex: f32) -> ThumbPose {
    ThumbPose {
        cmc_flex,
        cmc_abduct,
        cmc_roll,
        mcp_flex,
        ip_flex,
    }
}

fn finger(mcp: f32, pip: f32, dip: f32, spread: f32) -> FingerPose {
    FingerPose {
        mcp_flex: mcp,
        mcp_spread: spread,
        pip_flex: pip,
        dip_flex: dip,
    }
}

impl HandPose {
    /// The 21 joint angles in [`DOF_NAMES`] order (the global rotation is not among them).
    pub fn dofs(&self) -> [f32; 21] {
        let t = &self.thumb;
        let mut out = [0.0; 21];
        out[..5].copy_from_slice(&[t.cmc_flex, t.cmc_abduct, t.cmc_roll, t.mcp_flex, t.ip_flex]);
        for (i, f) in [self.index, self.middle, self.ring, self.little]
            .iter()
            .enumerate()
        {
            out[5 + 4 * i..9 + 4 * i].copy_from_slice(&[
                f.mcp_flex,
                f.mcp_spread,
                f.pip_flex,
                f.dip_flex,
            ]);
        }
        out
    }

    pub fn from_dofs(global: [f32; 3], d: &[f32; 21]) -> Self {
        let f = |i: usize| FingerPose {
            mcp_flex: d[5 + 4 * i],
            mcp_spread: d[6 + 4 * i],
            pip_flex: d[7 + 4 * i],
            dip_flex: d[8 + 4 * i],
        };
        Self {
            global,
            thumb: ThumbPose {
                cmc_flex: d[0],
                cmc_abduct: d[1],
                cmc_roll: d[2],
                mcp_flex: d[3],
                ip_flex: d[4],
            },
            index: f(0),
            middle: f(1),
            ring: f(2),
            little: f(3),
        }
    }

    /// 24 numbers: global axis-angle then the 21 joint angles (a flat vector for learning).
    pub fn to_vector(&self) -> Vec<f32> {
        let mut v = self.global.to_vec();
        v.extend_from_slice(&self.dofs());
        v
    }

    pub fn from_vector(v: &[f32]) -> Result<Self> {
        if v.len() != 24 {
            return Err(Error::InvalidArgument(format!(
                "a pose vector has 24 numbers (3 global + 21 joint angles), {} given",
                v.len()
            )));
        }
        let mut d = [0.0; 21];
        d.copy_from_slice(&v[3..]);
        Ok(Self::from_dofs([v[0], v[1], v[2]], &d))
    }

    /// A named pose: one of [`NAMED_POSES`].
    pub fn named(name: &str) -> Result<Self> {
        let open = FingerPose::default();
        let thumb_rest = ThumbPose::default();
        let fist_finger = finger(1.5, 1.7, 0.9, 0.0);
        // The thumb folded over the curled fingers (point, victory, three, rock).
        let folded_thumb = ThumbPose {
            cmc_flex: 0.6,
            cmc_abduct: 0.2,
            cmc_roll: 0.25,
            mcp_flex: 0.5,
            ip_flex: 0.5,
        };
        let p = match name {
            "open" => Self::default(),
            "relaxed" => Self {
                thumb: thumb(0.15, 0.25, 0.1, 0.15, 0.2),
                index: finger(0.2, 0.3, 0.15, 0.0),
                middle: finger(0.25, 0.4, 0.2, 0.0),
                ring: finger(0.3, 0.5, 0.25, 0.0),
                little: finger(0.35, 0.55, 0.3, 0.0),
                ..Self::default()
            },
            "fist" => Self {
                thumb: thumb(0.55, 0.25, 0.25, 0.55, 0.6),
                index: finger(1.45, 1.65, 0.9, 0.0),
                middle: finger(1.5, 1.7, 0.9, 0.0),
                ring: finger(1.5, 1.7, 0.9, 0.0),
                little: finger(1.5, 1.65, 0.9, 0.0),
                ..Self::default()
            },
            "pinch" => Self {
                thumb: thumb(0.74, 0.3, 0.12, 0.03, 0.05),
                index: finger(0.75, 0.85, 0.45, 0.0),
                middle: finger(0.35, 0.45, 0.2, 0.0),
                ring: finger(0.3, 0.4, 0.2, 0.0),
                little: finger(0.3, 0.4, 0.2, 0.0),
                ..Self::default()
            },
            "point" => Self {
                thumb: thumb(0.6, 0.2, 0.25, 0.5, 0.5),
                index: open,
                middle: finger(1.5, 1.7, 0.9, 0.0),
                ring: finger(1.5, 1.7, 0.9, 0.0),
                little: finger(1.5, 1.65, 0.9, 0.0),
                ..Self::default()
            },
            "ok" => Self {
                thumb: thumb(0.58, 0.3, -0.35, 0.19, 0.05),
                index: finger(0.8, 1.0, 0.6, 0.05),
                middle: finger(0.1, 0.1, 0.05, 0.0),
                ring: finger(0.15, 0.1, 0.05, -0.1),
                little: finger(0.2, 0.1, 0.05, -0.2),
                ..Self::default()
            },
            "thumbs-up" => Self {
                thumb: thumb(-0.2, 0.1, 0.0, 0.0, -0.1),
                index: finger(1.5, 1.7, 0.9, 0.0),
                middle: finger(1.5, 1.7, 0.9, 0.0),
                ring: finger(1.5, 1.7, 0.9, 0.0),
                little: finger(1.5, 1.65, 0.9, 0.0),
                ..Self::default()
            },
            "victory" => Self {
                thumb: thumb(0.6, 0.2, 0.25, 0.5, 0.5),
                index: finger(0.0, 0.0, 0.0, 0.2),
                middle: finger(0.0, 0.0, 0.0, -0.15),
                ring: finger(1.5, 1.7, 0.9, 0.0),
                little: finger(1.5, 1.65, 0.9, 0.0),
                ..Self::default()
            },
            "spread" => Self {
                thumb: ThumbPose {
                    cmc_abduct: 0.1,
                    cmc_flex: -0.3,
                    ..thumb_rest
                },
                index: finger(-0.1, 0.0, 0.0, 0.3),
                middle: finger(-0.1, 0.0, 0.0, 0.05),
                ring: finger(-0.1, 0.0, 0.0, -0.2),
                little: finger(-0.1, 0.0, 0.0, -0.35),
                ..Self::default()
            },
            "three" => Self {
                thumb: folded_thumb,
                index: finger(0.0, 0.05, 0.0, 0.15),
                middle: finger(0.0, 0.05, 0.0, 0.0),
                ring: finger(0.05, 0.05, 0.0, -0.15),
                little: fist_finger,
                ..Self::default()
            },
            "four" => Self {
                // The thumb across the palm.
                thumb: thumb(0.85, 0.05, 0.35, 0.6, 0.4),
                index: finger(0.0, 0.05, 0.0, 0.2),
                middle: finger(0.0, 0.05, 0.0, 0.0),
                ring: finger(0.0, 0.05, 0.0, -0.15),
                little: finger(0.05, 0.05, 0.0, -0.3),
                ..Self::default()
            },
            "call" => Self {
                thumb: thumb(-0.25, 0.3, 0.0, 0.0, -0.1),
                index: fist_finger,
                middle: fist_finger,
                ring: fist_finger,
                little: finger(0.0, 0.05, 0.0, -0.4),
                ..Self::default()
            },
            "rock" => Self {
                thumb: folded_thumb,
                index: finger(0.0, 0.05, 0.0, 0.1),
                middle: fist_finger,
                ring: fist_finger,
                little: finger(0.0, 0.05, 0.0, -0.3),
                ..Self::default()
            },
            "grasp" => Self {
                // A power grasp around a handle about 4 cm across.
                thumb: thumb(0.45, 0.55, 0.35, 0.35, 0.35),
                index: finger(0.85, 1.15, 0.6, 0.0),
                middle: finger(0.9, 1.2, 0.6, 0.0),
                ring: finger(0.95, 1.2, 0.65, 0.0),
                little: finger(1.0, 1.2, 0.65, -0.05),
                ..Self::default()
            },
            "sphere" => Self {
                // Fingers spread around a ball.
                thumb: thumb(0.3, 0.7, 0.4, 0.2, 0.25),
                index: finger(0.55, 0.7, 0.4, 0.25),
                middle: finger(0.55, 0.75, 0.4, 0.05),
                ring: finger(0.6, 0.75, 0.4, -0.15),
                little: finger(0.65, 0.75, 0.4, -0.35),
                ..Self::default()
            },
            "tripod" => Self {
                // Thumb, index and middle tips together (holding a pen).
                thumb: thumb(0.74, 0.3, 0.12, 0.03, 0.05),
                index: finger(0.75, 0.85, 0.45, 0.0),
                middle: finger(0.8, 0.8, 0.4, 0.1),
                ring: finger(1.2, 1.4, 0.8, 0.0),
                little: finger(1.25, 1.4, 0.8, 0.0),
                ..Self::default()
            },
            "key" => Self {
                // Lateral pinch: the thumb pad on the side of the curled index.
                thumb: thumb(0.35, 0.0, 0.05, 0.3, 0.35),
                index: finger(0.9, 1.3, 0.6, 0.0),
                middle: finger(1.2, 1.5, 0.8, 0.0),
                ring: finger(1.3, 1.55, 0.85, 0.0),
                little: finger(1.35, 1.55, 0.85, 0.0),
                ..Self::default()
            },
            "flat" => Self {
                thumb: ThumbPose {
                    cmc_flex: 0.1,
                    cmc_abduct: 0.0,
                    ..thumb_rest
                },
                index: finger(0.0, 0.0, 0.0, -0.08),
                middle: finger(0.0, 0.0, 0.0, 0.0),
                ring: finger(0.0, 0.0, 0.0, 0.08),
                little: finger(0.0, 0.0, 0.0, 0.15),
                ..Self::default()
            },
            "hook" => Self {
                // Carrying a bag: MCPs straight, PIPs and DIPs flexed.
                thumb: thumb(0.1, 0.2, 0.1, 0.1, 0.2),
                index: finger(0.1, 1.5, 0.9, 0.0),
                middle: finger(0.1, 1.55, 0.95, 0.0),
                ring: finger(0.15, 1.55, 0.95, 0.0),
                little: finger(0.2, 1.5, 0.9, 0.0),
                ..Self::default()
            },
            other => {
                return Err(Error::InvalidArgument(format!(
                    "unknown pose '{other}': one of {}, a JSON file or 'random'",
                    NAMED_POSES.join(", ")
                )))
            }
        };
        Ok(p)
    }

    /// Parses JSON (see the module documentation).
    pub fn from_json(text: &str) -> Result<Self> {
        serde_json::from_str(text).map_err(|e| Error::InvalidArgument(format!("pose JSON: {e}")))
    }

    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default()
    }

    /// The first joint angle outside `dofs`' limits (by more than `slack` radians), if any.
    pub fn check_limits(&self, dofs: &[Dof], slack: f32) -> Result<()> {
        for (i, (&a, d)) in self.dofs().iter().zip(dofs).enumerate() {
            let (lo, hi) = (d.limits[0] as f32 - slack, d.limits[1] as f32 + slack);
            if !a.is_finite() || a < lo || a > hi {
                return Err(Error::InvalidArgument(format!(
                    "{} = {a} rad lies outside its limits [{:.3}, {:.3}]",
                    DOF_NAMES[i], d.limits[0], d.limits[1]
                )));
            }
        }
        if self.global.iter().any(|x| !x.is_finite()) {
            return Err(Error::InvalidArgument(
                "global rotation is not finite".into(),
            ));
        }
        Ok(())
    }

    /// The same pose with every joint angle clamped into `dofs`' limits.
    pub fn clamped(&self, dofs: &[Dof]) -> Self {
        let mut d = self.dofs();
        for (a, dof) in d.iter_mut().zip(dofs) {
            *a = a.clamp(dof.limits[0] as f32, dof.limits[1] as f32);
        }
        Self::from_dofs(self.global, &d)
    }

    /// A random plausible pose within `dofs`' limits, from the hand's synergies: one closure
    /// level shared by the fingers (ring and little follow the middle finger closely, as their
    /// tendons couple them; the index breaks away more often), MCP and PIP curling together
    /// with DIP following PIP, spread fanning out as the fingers open and closing as they curl,
    /// and the thumb opposing more the more the hand closes. With `random_global` the whole
    /// hand takes a uniformly random orientation.
    pub fn random(rng: &mut Rng, dofs: &[Dof], random_global: bool) -> Self {
        let mut d = [0.0f32; 21];
        let closure = rng.uniform(0.0, 1.0);
        // Chance that a finger takes its own level (index, middle, ring, little).
        const BREAK: [f32; 4] = [0.3, 0.15, 0.1, 0.15];
        // How strongly each finger follows the one before it.
        const FOLLOW: [f32; 4] = [0.0, 0.6, 0.8, 0.8];
        let fan = rng.uniform(0.0, 1.0);
        let mut prev = closure;
        for f in 0..4 {
            let own = if rng.uniform(0.0, 1.0) < BREAK[f] {
                // Departures go to the extremes: a finger pointing out or tucked in.
                if rng.uniform(0.0, 1.0) < 0.5 {
                    rng.uniform(0.0, 0.2)
                } else {
                    rng.uniform(0.75, 1.0)
                }
            } else {
                let base = FOLLOW[f] * prev + (1.0 - FOLLOW[f]) * closure;
                (base + 0.08 * rng.normal()).clamp(0.0, 1.0)
            };
            prev = own;
            let lim = |k: usize| dofs[5 + 4 * f + k].limits;
            let span = |k: usize, t: f32| {
                let [lo, hi] = lim(k);
                (lo as f32 + (hi - lo) as f32 * t).clamp(lo as f32, hi as f32)
            };
            // MCP from slight hyperextension (t = 0) to its limit; PIP the same level, jittered.
            let mcp_t = (own + 0.1 * rng.normal()).clamp(0.0, 1.0);
            let pip_t = (own + 0.1 * rng.normal()).clamp(0.0, 1.0);
            d[5 + 4 * f] = span(0, 0.15 + 0.8 * mcp_t);
            d[7 + 4 * f] = span(2, 0.03 + 0.9 * pip_t);
            let [dlo, dhi] = lim(3);
            d[8 + 4 * f] =
                (0.67 * d[7 + 4 * f] + 0.06 * rng.normal()).clamp(dlo as f32, dhi as f32);
            // Spread: a fan (index radial, little ulnar), shrinking as the finger curls.
            const FAN: [f32; 4] = [0.25, 0.03, -0.15, -0.3];
            let [slo, shi] = lim(1);
            let spread = FAN[f] * fan * (1.0 - 0.8 * own) + 0.04 * rng.normal();
            d[6 + 4 * f] = spread.clamp(slo as f32, shi as f32);
        }
        // The thumb: opposition (abduction, roll, CMC flexion) and its MCP and IP flexion grow
        // with the hand's closure, each with its own jitter; sometimes it sticks out.
        let tc = if rng.uniform(0.0, 1.0) < 0.2 {
            rng.uniform(0.0, 0.15)
        } else {
            (closure + 0.15 * rng.normal()).clamp(0.0, 1.0)
        };
        let thumb = [
            (0, 0.2 + 0.55 * tc, 0.12),
            (1, 0.3 + 0.25 * tc, 0.15),
            (2, 0.35 + 0.25 * tc, 0.12),
            (3, 0.25 + 0.45 * tc, 0.12),
            (4, 0.25 + 0.45 * tc, 0.12),
        ];
        for (k, t, sd) in thumb {
            let [lo, hi] = dofs[k].limits;
            let x = lo as f32 + (hi - lo) as f32 * (t + sd * rng.normal());
            d[k] = x.clamp(lo as f32, hi as f32);
        }
        let global = if random_global {
            random_rotation(rng)
        } else {
            [0.0; 3]
        };
        Self::from_dofs(global, &d)
    }

    /// A pose as people make them: with probability `synergy_rate` (by default
    /// [`DEFAULT_SYNERGY_RATE`]) one of [`HandPose::random`], else a named gesture drawn by
    /// [`GESTURE_WEIGHTS`] with every joint jittered (σ = 0.08 rad) and clamped into the limits.
    /// Returns the gesture's name, or `"synergy"`. The global rotation is zero.
    pub fn natural(rng: &mut Rng, dofs: &[Dof], synergy_rate: f64) -> Result<(Self, &'static str)> {
        if rng.next_f64() < synergy_rate {
            return Ok((Self::random(rng, dofs, false), "synergy"));
        }
        let total: f32 = GESTURE_WEIGHTS.iter().map(|w| w.1).sum();
        let mut x = rng.uniform(0.0, total);
        let mut name = GESTURE_WEIGHTS[GESTURE_WEIGHTS.len() - 1].0;
        for &(g, w) in &GESTURE_WEIGHTS {
            if x < w {
                name = g;
                break;
            }
            x -= w;
        }
        let mut d = Self::named(name)?.dofs();
        for a in &mut d {
            *a += 0.08 * rng.normal();
        }
        Ok((Self::from_dofs([0.0; 3], &d).clamped(dofs), name))
    }
}

/// A uniformly random rotation as an axis-angle vector.
pub fn random_rotation(rng: &mut Rng) -> [f32; 3] {
    // Uniform unit quaternion (Shoemake), then its axis-angle.
    let (u1, u2, u3) = (rng.next_f64(), rng.next_f64(), rng.next_f64());
    let tau = std::f64::consts::TAU;
    let q = glam::DQuat::from_xyzw(
        (1.0 - u1).sqrt() * (tau * u2).sin(),
        (1.0 - u1).sqrt() * (tau * u2).cos(),
        u1.sqrt() * (tau * u3).sin(),
        u1.sqrt() * (tau * u3).cos(),
    )
    .normalize();
    let (axis, angle) = q.to_axis_angle();
    let v = axis * angle;
    [v.x as f32, v.y as f32, v.z as f32]
}

/// Hand shape as scale factors (1 = the template). Applied to the rest hand before posing:
/// each bone's part of the surface is scaled about its joint, along the bone by the length
/// factor and across it by the thickness factor; the skeleton follows.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HandShape {
    /// Uniform size of the whole hand.
    pub scale: f32,
    /// Palm (wrist to knuckles) length.
    pub palm_length: f32,
    /// Palm width (across the knuckles).
    pub palm_width: f32,
    /// Palm thickness (back to palm).
    pub palm_thickness: f32,
    /// Bone lengths of thumb, index, middle, ring, little.
    pub finger_length: [f32; 5],
    /// Thickness of thumb, index, middle, ring, little.
    pub finger_thickness: [f32; 5],
}

impl Default for HandShape {
    fn default() -> Self {
        Self {
            scale: 1.0,
            palm_length: 1.0,
            palm_width: 1.0,
            palm_thickness: 1.0,
            finger_length: [1.0; 5],
            finger_thickness: [1.0; 5],
        }
    }
}

impl HandShape {
    pub fn from_json(text: &str) -> Result<Self> {
        let s: Self = serde_json::from_str(text)
            .map_err(|e| Error::InvalidArgument(format!("shape JSON: {e}")))?;
        s.check()?;
        Ok(s)
    }

    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default()
    }

    /// Every factor must be in [0.5, 2].
    pub fn check(&self) -> Result<()> {
        let all = [
            self.scale,
            self.palm_length,
            self.palm_width,
            self.palm_thickness,
        ]
        .into_iter()
        .chain(self.finger_length)
        .chain(self.finger_thickness);
        for (i, x) in all.enumerate() {
            if !(0.5..=2.0).contains(&x) {
                return Err(Error::InvalidArgument(format!(
                    "shape factor #{i} = {x} lies outside [0.5, 2]"
                )));
            }
        }
        Ok(())
    }

    /// A random plausible shape: size ±12 %, proportions ±8 %.
    pub fn random(rng: &mut Rng) -> Self {
        let mut f = |s: f32| (1.0 + s * rng.normal()).clamp(1.0 - 2.0 * s, 1.0 + 2.0 * s);
        Self {
            scale: f(0.06),
            palm_length: f(0.04),
            palm_width: f(0.04),
            palm_thickness: f(0.05),
            finger_length: [f(0.04), f(0.04), f(0.04), f(0.04), f(0.04)],
            finger_thickness: [f(0.05), f(0.05), f(0.05), f(0.05), f(0.05)],
        }
    }
}
