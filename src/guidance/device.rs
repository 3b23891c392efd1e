//! Haptic device presets (REFERENCE.md, limits as the CHAI3D drivers set them) and the
//! device's output, the [`Wrench`]. How C-space forces reach a device is
//! [`super::mapping`].

/// Names accepted by [`Device::by_name`].
pub const DEVICE_NAMES: &[&str] = &["omni", "desktop", "premium"];

/// One device's limits.
#[derive(Clone, Debug, PartialEq)]
pub struct Device {
    /// Preset name.
    pub name: &'static str,
    /// Model.
    pub model: &'static str,
    /// Largest force (N).
    pub max_force: f64,
    /// Largest continuous force (N); guidance forces are sustained, so they stay below it.
    pub continuous_force: f64,
    /// Largest torque (N·m); 0 for a 3-DOF-force device.
    pub max_torque: f64,
    /// Largest stable stiffness (N/m).
    pub max_stiffness: f64,
    /// Largest damping (N·s/m).
    pub max_damping: f64,
    /// Workspace radius (m).
    pub workspace_radius: f64,
    /// Servo rate (Hz).
    pub rate_hz: f64,
}

impl Device {
    /// Phantom Omni: 3.3 N, 700 N/m, 5 N·s/m, 0.10 m; continuous 0.88 N; force in 3 DOF.
    pub fn omni() -> Device {
        Device {
            name: "omni",
            model: "Phantom Omni",
            max_force: 3.3,
            continuous_force: 0.88,
            max_torque: 0.0,
            max_stiffness: 700.0,
            max_damping: 5.0,
            workspace_radius: 0.10,
            rate_hz: 1000.0,
        }
    }

    /// Phantom Desktop: 7.9 N, 1000 N/m, 5 N·s/m, 0.10 m; force in 3 DOF. Its continuous
    /// force is not in REFERENCE.md: a quarter of the peak is assumed (unverified).
    pub fn desktop() -> Device {
        Device {
            name: "desktop",
            model: "Phantom Desktop",
            max_force: 7.9,
            continuous_force: 7.9 / 4.0,
            max_torque: 0.0,
            max_stiffness: 1000.0,
            max_damping: 5.0,
            workspace_radius: 0.10,
            rate_hz: 1000.0,
        }
    }

    /// Phantom Premium 1.5 6-DOF: 8.5 N, 0.188 N·m, 800 N/m, 5 N·s/m, 0.12 m. Continuous
    /// force assumed a quarter of the peak (unverified).
    pub fn premium() -> Device {
        Device {
            name: "premium",
            model: "Phantom Premium 1.5 6-DOF",
            max_force: 8.5,
            continuous_force: 8.5 / 4.0,
            max_torque: 0.188,
            max_stiffness: 800.0,
            max_damping: 5.0,
            workspace_radius: 0.12,
            rate_hz: 1000.0,
        }
    }

    /// The preset called `name` (see [`DEVICE_NAMES`]).
    pub fn by_name(name: &str) -> Option<Device> {
        match name {
            "omni" => Some(Device::omni()),
            "desktop" => Some(Device::desktop()),
            "premium" => Some(Device::premium()),
            _ => None,
        }
    }

    /// Whether the device exerts torques (6-DOF force feedback).
    pub fn has_torque(&self) -> bool {
        self.max_torque > 0.0
    }
}

/// Device output: force (N) along x, y, z, then torque (N·m) about x, y, z.
pub type Wrench = [f64; 6];
