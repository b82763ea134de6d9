//! The grasp rule of a closed-loop attempt: when the gripper closes, whether
//! its fingers can close on the brick, and where the brick then sits in them.
//!
//! The expert's recorded grasp closes the fingers with the TCP exactly at the
//! pick pose (the centre of the brick on the feeder). A policy's TCP is never
//! exactly there, so the rule follows the gripper's geometry instead of a
//! tolerance ball:
//!
//! * **When it closes.** The first step at which, not yet holding a brick, the
//!   TCP is at most `close_above_m` (10 mm) above the pick height
//!   and horizontally within `reach_m` (115 mm, half the brick's
//!   length: a finger is over the brick) of the pick point. The expert's
//!   descent arrives at the pick height exactly, so its replay closes at its
//!   recorded grasp frame; the frame before is 25 mm above (a 10 fps descent),
//!   outside the rule.
//! * **Whether it holds.** At that step the brick must lie between the open
//!   fingers, in the tool frame: its half extent across the fingers' patch,
//!   `(w/2)/cos ψ + (f/2)·|tan ψ|` (w = 113 mm across, f = the finger's width,
//!   ψ the brick's yaw against the fingers), plus its offset along the closing
//!   axis must fit in half the open width; the fingers' patch must lie on the
//!   brick along its length; the fingers must cover at least
//!   `min_contact_m` of its height; and the tool may be tilted
//!   from the brick's vertical by at most `max_tilt_deg`.
//!   Otherwise the fingers close on nothing or on the brick's top: a **miss**
//!   ([`GraspOutcome::Missed`]), which ends the attempt.
//! * **Where the brick sits.** Two parallel jaws closing on a brick centre it
//!   along the closing axis and square its yaw to their faces; nothing moves it
//!   along the fingers (the brick's length) or in height. So the brick is held
//!   at its offset along the fingers and in height, as it was when they closed
//!   ([`GraspOutcome::Held`]), and that offset travels with it to the wall: the
//!   camera sees it, the collision checks test it, and the release drops it
//!   there.
//!
//! # The figures
//!
//! The paper names an OnRobot 2FGP20; its fingers as sold close no narrower
//! than about 170 mm (external grip 170–430 mm, stroke 260 mm, in a reseller's
//! catalogue of the product, not OnRobot's datasheet), so a gripper that closes
//! across a 113 mm brick has custom fingers. This stand-in's fingers
//! ([`crate::links::gripper`]) are 12 mm thick, 50 mm wide and 80 mm long,
//! spanning 100–180 mm below the flange; the TCP is 160 mm below it. The
//! **open width** is 153 mm, 20 mm of travel either side of the brick — our
//! choice, fixed from the geometry before any evaluation, well inside the
//! 2FGP20's stroke. The other figures (10 mm, 115 mm, 30 mm of contact, 5° of
//! tilt) are likewise fixed from the geometry, not fitted to any walls.

use bricklay_schema::meta::GripperDescription;
use bricklay_schema::outcome::GraspRule;
use bricklay_schema::robot::RobotDescription;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::wall::{BRICK_HEIGHT, BRICK_LENGTH};

/// The fingers' travel either side of the brick when open (m).
pub const OPEN_CLEARANCE_M: f64 = 0.020;

/// Why a gripper description has no grasp rule.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GraspRuleError {
    /// No part of the gripper is named `finger…`.
    #[error("the gripper description has no finger part (a part whose name starts with `finger`)")]
    NoFinger,
}

/// The rule for `gripper` on `robot` (whose TCP offset places the TCP): the
/// finger's width and span from its first `finger…` part, the open width
/// [`OPEN_CLEARANCE_M`] either side of the grip width.
pub fn rule_for(gripper: &GripperDescription, robot: &RobotDescription) -> Result<GraspRule, GraspRuleError> {
    let finger = gripper.parts.iter().find(|p| p.name.starts_with("finger")).ok_or(GraspRuleError::NoFinger)?;
    let tcp_depth = robot.tcp_offset.xyz[2];
    let z = finger.pose.xyz[2] - tcp_depth;
    let half = finger.size[2] / 2.0;
    Ok(GraspRule {
        open_width_m: gripper.grip_width_m + 2.0 * OPEN_CLEARANCE_M,
        close_above_m: 0.010,
        reach_m: BRICK_LENGTH / 2.0,
        min_contact_m: 0.030,
        max_tilt_deg: 5.0,
        finger_width_m: finger.size[1],
        finger_span_m: [z - half, z + half],
        brick_m: [gripper.grip_width_m, BRICK_LENGTH, BRICK_HEIGHT],
    })
}

/// Whether the gripper closes with the TCP at `tcp`, the brick waiting at
/// `pick` (its TCP-convention pose: the TCP that holds it centred).
pub fn closes(rule: &GraspRule, tcp: &Isometry3<f64>, pick: &Isometry3<f64>) -> bool {
    let d = tcp.translation.vector - pick.translation.vector;
    d.z <= rule.close_above_m && d.xy().norm() <= rule.reach_m
}

/// What closing the fingers with the TCP at `tcp` does to the brick at
/// `pick` (module docs).
pub fn close(rule: &GraspRule, tcp: &Isometry3<f64>, pick: &Isometry3<f64>) -> GraspOutcome {
    let rel = tcp.inverse() * pick;
    let [dx, dy, dz] = [rel.translation.x, rel.translation.y, rel.translation.z];
    let x = rel.rotation * Vector3::x();
    let mut yaw = x.y.atan2(x.x).rem_euclid(std::f64::consts::PI);
    if yaw > std::f64::consts::FRAC_PI_2 {
        yaw -= std::f64::consts::PI;
    }
    let tilt = (rel.rotation * Vector3::z()).z.clamp(-1.0, 1.0).acos().to_degrees();
    let offset = GraspOffset {
        along_mm: dy * 1e3,
        height_mm: dz * 1e3,
        across_mm: dx * 1e3,
        yaw_deg: yaw.to_degrees(),
        tilt_deg: tilt,
    };
    let [w, l, h] = rule.brick_m;
    let f = rule.finger_width_m;
    let half_extent = (w / 2.0) / yaw.cos() + (f / 2.0) * yaw.tan().abs();
    let room = rule.open_width_m / 2.0;
    let [f0, f1] = rule.finger_span_m;
    let contact = f1.min(dz + h / 2.0) - f0.max(dz - h / 2.0);
    let miss = if tilt > rule.max_tilt_deg {
        Some(format!("the tool is tilted {tilt:.1}° from the brick's vertical (at most {}°)", rule.max_tilt_deg))
    } else if yaw.abs() >= std::f64::consts::FRAC_PI_4 || dx.abs() + half_extent > room {
        Some(format!(
            "the brick is not between the open fingers: {:.1} mm across and {:.1}° of yaw need {:.1} mm of the {:.1} mm \
             either side",
            dx * 1e3,
            yaw.to_degrees(),
            (dx.abs() + half_extent) * 1e3,
            room * 1e3
        ))
    } else if dy.abs() > (l - f) / 2.0 {
        Some(format!(
            "the fingers are {:.1} mm along the brick from its centre, past its end (at most {:.1} mm)",
            dy * 1e3,
            (l - f) / 2.0 * 1e3
        ))
    } else if contact < rule.min_contact_m {
        Some(format!(
            "the fingers cover {:.1} mm of the brick's height (at least {:.1} mm)",
            contact.max(0.0) * 1e3,
            rule.min_contact_m * 1e3
        ))
    } else {
        None
    };
    match miss {
        Some(why) => GraspOutcome::Missed { offset, why },
        None => GraspOutcome::Held {
            grip: Isometry3::from_parts(Translation3::new(0.0, dy, dz), UnitQuaternion::identity()),
            offset,
        },
    }
}

/// Where the brick was in the fingers when they closed (tool frame).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GraspOffset {
    /// Along the fingers, the brick's length (mm): kept while held.
    pub along_mm: f64,
    /// Along the tool z axis, down (mm; positive: the brick is below the TCP): kept.
    pub height_mm: f64,
    /// Along the closing axis (mm): the jaws centre it.
    pub across_mm: f64,
    /// The brick's yaw against the fingers (deg, −90…90): the jaws square it.
    pub yaw_deg: f64,
    /// The tool's tilt from the brick's vertical (deg).
    pub tilt_deg: f64,
}

/// What closing the fingers did.
#[derive(Debug, Clone, PartialEq)]
pub enum GraspOutcome {
    /// The brick is held at `grip` from the TCP (its TCP-convention pose in the
    /// tool frame: the carried brick is at `tcp * grip`).
    Held {
        /// The brick's pose in the tool frame.
        grip: Isometry3<f64>,
        /// Where it was when the fingers closed.
        offset: GraspOffset,
    },
    /// The fingers closed on nothing or on the brick's top.
    Missed {
        /// Where the brick was.
        offset: GraspOffset,
        /// Why the fingers could not hold it.
        why: String,
    },
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::links::{gripper, robot_with_gripper};
    use crate::wall::BRICK_WIDTH;
    use bricklay_schema::robot::PoseXyzQuat;

    fn rule() -> GraspRule {
        let robot = robot_with_gripper(RobotDescription::irb2600_12_185(), PoseXyzQuat::translation(0.0, 0.0, 0.0));
        rule_for(&gripper(), &robot).unwrap()
    }

    fn tool_down(x: f64, y: f64, z: f64, yaw_deg: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_deg.to_radians())
                * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
        )
    }

    #[test]
    fn the_figures_follow_the_gripper_geometry() {
        let r = rule();
        assert!((r.open_width_m - 0.153).abs() < 1e-12, "{}", r.open_width_m);
        assert!((r.finger_width_m - 0.05).abs() < 1e-12);
        assert!(
            (r.finger_span_m[0] + 0.06).abs() < 1e-12 && (r.finger_span_m[1] - 0.02).abs() < 1e-12,
            "{:?}",
            r.finger_span_m
        );
        assert_eq!(r.brick_m, [BRICK_WIDTH, BRICK_LENGTH, BRICK_HEIGHT]);
    }

    #[test]
    fn closes_at_the_pick_height_not_a_frame_above() {
        let r = rule();
        let pick = tool_down(1.4, -0.3, 0.33, 90.0);
        assert!(closes(&r, &pick, &pick));
        assert!(closes(&r, &tool_down(1.4, -0.3, 0.339, 90.0), &pick));
        assert!(!closes(&r, &tool_down(1.4, -0.3, 0.355, 90.0), &pick), "25 mm above: the expert's frame before");
        assert!(!closes(&r, &tool_down(1.4 + 0.12, -0.3, 0.33, 90.0), &pick), "beside the brick");
    }

    #[test]
    fn a_centred_grasp_holds_the_brick_exactly_at_the_tcp() {
        let pick = tool_down(1.4, -0.3, 0.33, 90.0);
        match close(&rule(), &pick, &pick) {
            GraspOutcome::Held { grip, .. } => {
                assert!(grip.translation.vector.norm() < 1e-12 && grip.rotation.angle() < 1e-12)
            }
            m => panic!("{m:?}"),
        }
    }

    #[test]
    fn an_offset_along_the_fingers_and_in_height_is_kept_across_and_yaw_are_squared() {
        let pick = tool_down(1.4, -0.3, 0.33, 90.0);
        // The tool 20 mm off along the brick's length (tool y at yaw 90° is world −x),
        // 8 mm across it (world y), 5 mm above, turned 2°.
        let tcp = pick
            * Isometry3::from_parts(
                Translation3::new(0.008, 0.020, -0.005),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 2f64.to_radians()),
            );
        let GraspOutcome::Held { grip, offset } = close(&rule(), &tcp, &pick) else { panic!() };
        let carried = tcp * grip;
        let d = tcp.inverse_transform_vector(&(carried.translation.vector - tcp.translation.vector));
        assert!(d.x.abs() < 1e-12, "centred across: {d:?}");
        assert!((d.y + 0.020 * 2f64.to_radians().cos()).abs() < 2e-3, "kept along: {d:?}");
        assert!((d.z - 0.005).abs() < 1e-9, "kept in height: {d:?}");
        assert!((offset.yaw_deg + 2.0).abs() < 1e-9, "{offset:?}");
        assert!((carried.rotation.angle_to(&tcp.rotation)) < 1e-12, "squared to the fingers");
    }

    #[test]
    fn outside_the_open_fingers_is_a_miss() {
        let r = rule();
        let pick = tool_down(1.4, -0.3, 0.33, 90.0);
        let at = |x: f64, y: f64, z: f64, yaw: f64| {
            close(
                &r,
                &(pick
                    * Isometry3::from_parts(
                        Translation3::new(x, y, z),
                        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw.to_radians()),
                    )),
                &pick,
            )
        };
        assert!(matches!(at(0.019, 0.0, 0.0, 0.0), GraspOutcome::Held { .. }));
        for (x, y, z, yaw, says) in [
            (0.021, 0.0, 0.0, 0.0, "between the open fingers"),
            (0.0, 0.0, 0.0, 35.0, "between the open fingers"),
            (0.019, 0.0, 0.0, 4.0, "between the open fingers"),
            (0.0, 0.095, 0.0, 0.0, "past its end"),
            (0.0, 0.0, -0.025, 0.0, "height"),
        ] {
            match at(x, y, z, yaw) {
                GraspOutcome::Missed { why, .. } => assert!(why.contains(says), "{x} {y} {z} {yaw}: {why}"),
                h => panic!("{x} {y} {z} {yaw}: {h:?}"),
            }
        }
        let tilted = pick * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 8f64.to_radians());
        assert!(matches!(close(&r, &tilted, &pick), GraspOutcome::Missed { why, .. } if why.contains("tilted")));
    }
}
