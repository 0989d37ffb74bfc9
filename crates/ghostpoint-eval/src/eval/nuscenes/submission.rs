//! Turning detections into nuScenes submission boxes, as OpenPCDet's `boxes_lidar_to_nusenes` /
//! `lidar_nusc_box_to_global` / `transform_det_annos_to_nusc_annos` do:
//!
//! * the box (LiDAR frame; heading about +z; velocity (vx, vy) in the LiDAR frame) is moved to the
//!   ego frame by the LIDAR_TOP `calibrated_sensor` pose and then to the global frame by the sample
//!   data's `ego_pose`; position, orientation quaternion and velocity vector are all transformed
//!   (the quaternion is composed, so a sensor or ego pitch/roll carries into the rotation);
//! * size is written in nuScenes order (w, l, h);
//! * the attribute is chosen from the speed: above 0.2 m/s `vehicle.moving` for car, truck, bus,
//!   trailer and construction vehicle, `cycle.with_rider` for bicycle and motorcycle,
//!   `pedestrian.moving` for pedestrians; at or below it `vehicle.stopped` for buses,
//!   `vehicle.parked` for the other vehicles, `cycle.without_rider` for cycles,
//!   `pedestrian.standing` for pedestrians; no attribute for barriers and traffic cones.
//!
//! The GT side has a constructor too ([`ground_truth_box`]), for the loader that reads the nuScenes
//! tables.
use super::EvalBox;
use crate::data::classes::DetClass;
use crate::geom::boxes::Box3d;
use crate::geom::transform::{Pose, Quat};

/// Speed above which a moving attribute is chosen (m/s).
pub const MOVING_SPEED: f64 = 0.2;

/// OpenPCDet's attribute heuristic for a class and a velocity.
pub fn default_attribute(class: DetClass, velocity: [f64; 2]) -> &'static str {
    let moving = (velocity[0] * velocity[0] + velocity[1] * velocity[1]).sqrt() > MOVING_SPEED;
    match class {
        DetClass::Car | DetClass::Truck | DetClass::Trailer | DetClass::ConstructionVehicle => {
            if moving {
                "vehicle.moving"
            } else {
                "vehicle.parked"
            }
        }
        DetClass::Bus => {
            if moving {
                "vehicle.moving"
            } else {
                "vehicle.stopped"
            }
        }
        DetClass::Bicycle | DetClass::Motorcycle => {
            if moving {
                "cycle.with_rider"
            } else {
                "cycle.without_rider"
            }
        }
        DetClass::Pedestrian => {
            if moving {
                "pedestrian.moving"
            } else {
                "pedestrian.standing"
            }
        }
        DetClass::Barrier | DetClass::TrafficCone => "",
    }
}

/// A prediction in the global frame from a LiDAR-frame box. `lidar_to_ego` is the LIDAR_TOP
/// `calibrated_sensor`, `ego_to_global` the sample data's `ego_pose`. A NaN velocity stays NaN (and
/// then has to be replaced before [`super::write_submission`], which refuses non-finite values).
pub fn prediction_from_lidar(
    sample_token: &str,
    b: &Box3d,
    class: DetClass,
    score: f64,
    lidar_to_ego: &Pose,
    ego_to_global: &Pose,
) -> EvalBox {
    let center = ego_to_global.apply(lidar_to_ego.apply(b.center));
    let rotation = ego_to_global.rotation.mul(lidar_to_ego.rotation).mul(Quat::from_yaw(b.yaw)).normalized();
    let v = ego_to_global.apply_vec(lidar_to_ego.apply_vec([b.velocity[0], b.velocity[1], 0.0]));
    let velocity = [v[0], v[1]];
    EvalBox {
        sample_token: sample_token.to_string(),
        translation: center,
        size: b.nuscenes_wlh(),
        rotation: rotation.to_wxyz(),
        velocity,
        ego_translation: [0.0; 3],
        num_pts: -1,
        detection_name: class,
        detection_score: score,
        attribute_name: default_attribute(class, velocity).to_string(),
        visibility: None,
    }
}

/// A ground-truth box from a `sample_annotation` (see the module doc of [`super`] for the fields).
#[allow(clippy::too_many_arguments)]
pub fn ground_truth_box(
    sample_token: &str,
    translation: [f64; 3],
    size_wlh: [f64; 3],
    rotation_wxyz: [f64; 4],
    velocity: [f64; 2],
    num_lidar_pts: i64,
    num_radar_pts: i64,
    class: DetClass,
    attribute_name: &str,
) -> EvalBox {
    EvalBox {
        sample_token: sample_token.to_string(),
        translation,
        size: size_wlh,
        rotation: rotation_wxyz,
        velocity,
        ego_translation: [0.0; 3],
        num_pts: num_lidar_pts + num_radar_pts,
        detection_name: class,
        detection_score: -1.0,
        attribute_name: attribute_name.to_string(),
        visibility: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    #[test]
    fn attribute_heuristic() {
        assert_eq!(default_attribute(DetClass::Car, [0.3, 0.0]), "vehicle.moving");
        assert_eq!(default_attribute(DetClass::Car, [0.1, 0.1]), "vehicle.parked");
        assert_eq!(default_attribute(DetClass::Bus, [0.0, 0.2]), "vehicle.stopped"); // 0.2 is not > 0.2
        assert_eq!(default_attribute(DetClass::Motorcycle, [5.0, 0.0]), "cycle.with_rider");
        assert_eq!(default_attribute(DetClass::Bicycle, [0.0, 0.0]), "cycle.without_rider");
        assert_eq!(default_attribute(DetClass::Pedestrian, [1.0, 0.0]), "pedestrian.moving");
        assert_eq!(default_attribute(DetClass::Pedestrian, [0.0, 0.0]), "pedestrian.standing");
        assert_eq!(default_attribute(DetClass::Barrier, [3.0, 0.0]), "");
        for c in DetClass::ALL {
            for v in [[0.0, 0.0], [3.0, 0.0]] {
                let a = default_attribute(c, v);
                assert!(a.is_empty() || super::super::ATTRIBUTE_NAMES.contains(&a));
            }
        }
    }

    #[test]
    fn lidar_box_goes_to_global() {
        // Sensor turned 90 degrees on the ego vehicle and 1 m forward; ego at (100, 200) heading +y.
        let cs = Pose::new(Quat::from_yaw(FRAC_PI_2), [1.0, 0.0, 1.8]);
        let ego = Pose::new(Quat::from_yaw(FRAC_PI_2), [100.0, 200.0, 0.0]);
        let mut b = Box3d::new([10.0, 0.0, -1.0], [4.5, 2.0, 1.6], 0.0);
        b.velocity = [2.0, 0.0];
        let p = prediction_from_lidar("tok", &b, DetClass::Car, 0.8, &cs, &ego);
        // LiDAR x → ego y; ego (1, 10, 0.8) → global (100 - 10, 200 + 1, 0.8).
        let close = |a: f64, b: f64| (a - b).abs() < 1e-9;
        assert!(
            close(p.translation[0], 90.0) && close(p.translation[1], 201.0) && close(p.translation[2], 0.8),
            "{:?}",
            p.translation
        );
        // Heading: 0 in the LiDAR frame → pi in the global frame; velocity likewise turned.
        assert!(close(p.yaw().abs(), std::f64::consts::PI));
        assert!(close(p.velocity[0], -2.0) && close(p.velocity[1], 0.0));
        assert_eq!(p.size, [2.0, 4.5, 1.6]);
        assert_eq!(p.attribute_name, "vehicle.moving");
        assert_eq!(p.num_pts, -1);
        let g =
            ground_truth_box("tok", [1.0, 2.0, 3.0], [2.0, 4.5, 1.6], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0], 3, 2, DetClass::Car, "");
        assert_eq!((g.num_pts, g.detection_score), (5, -1.0));
    }
}
