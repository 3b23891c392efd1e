//! The one device mapping of a scene, for `guide`, `sim`, `haptic` and the C API alike:
//! built from the scene's kind, its axes and the device preset.
//!
//! - `cspace`: [`Mapping::point`] — the first three axes on the device's translations.
//! - `rigid`: [`Mapping::rigid_axes`] — translations on the device's translations,
//!   roll/pitch/yaw on its gimbal 1:1 (rendered as torque only by a 6-DOF device).
//! - `robot`: [`Mapping::robot`] — the joint-space force rendered at the tool through the
//!   TX-90's (or the scene's chain's) Jacobian, [`crate::guidance::arm`].
//!
//! [`Mapping::render`] then turns a generalised force at a C-space point into the device
//! wrench, allocation-free, whatever the kind. [`contacts`] is the scene's reaction model
//! that goes with it.

use super::sensor::{RigidPenetration, RobotPenetration};
use crate::guidance::{Arm, BoxPenetration, Device, Mapping, PenetrationModel};
use crate::scene::{Scene, Space};

/// The mapping of `scene` on `device`. Errors (a chain the joint-space rendering does not
/// handle) name the scene.
pub fn for_scene(scene: &Scene, device: &Device) -> Result<Mapping, String> {
    match &scene.space {
        Space::CSpace(_) => Ok(Mapping::point(device, scene.dimension)),
        Space::Rigid(space) => Ok(Mapping::rigid_axes(
            device,
            &space.axes.free,
            &space.axes.lo,
            &space.axes.hi,
        )),
        Space::Robot(space) => {
            let arm = Arm::new(
                space.chain.clone(),
                space.base,
                space.tcp,
                &space.axes.lo,
                &space.axes.hi,
                &scene.start,
                &scene.goal,
                device,
            )
            .map_err(|e| format!("{}: {e}", scene.name))?;
            Ok(Mapping::robot(arm))
        }
    }
}

/// The reaction model of a scene's obstacles: boxes in C-space for point scenes (the
/// cube's outside is a wall), parry contact depth and normal of the part for rigid scenes
/// ([`RigidPenetration`]), joint torques of the links' contacts for robot scenes
/// ([`RobotPenetration`]).
pub fn contacts(scene: &Scene) -> Box<dyn PenetrationModel> {
    match &scene.space {
        Space::CSpace(boxes) => Box::new(BoxPenetration::new(scene.dimension, boxes.boxes(), true)),
        Space::Rigid(space) => Box::new(RigidPenetration::new(space.as_ref().clone())),
        Space::Robot(space) => Box::new(RobotPenetration::new(space.as_ref().clone())),
    }
}
