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
//! wrench, allocation-free, whatever the kind.

use crate::guidance::{Arm, Device, Mapping};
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
