//! Class vocabularies: the 10 nuScenes detection classes (with the devkit's category mapping), the 16
//! lidarseg / panoptic challenge classes (with the devkit's 32 → 16 merge), the Waymo label types, and
//! the nuScenes category / attribute / visibility tables.
use serde::{Deserialize, Serialize};

/// The nuScenes detection classes, in the devkit's `DETECTION_NAMES` order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DetClass {
    Car,
    Truck,
    Bus,
    Trailer,
    ConstructionVehicle,
    Pedestrian,
    Motorcycle,
    Bicycle,
    TrafficCone,
    Barrier,
}

impl DetClass {
    pub const ALL: [DetClass; 10] = [
        DetClass::Car,
        DetClass::Truck,
        DetClass::Bus,
        DetClass::Trailer,
        DetClass::ConstructionVehicle,
        DetClass::Pedestrian,
        DetClass::Motorcycle,
        DetClass::Bicycle,
        DetClass::TrafficCone,
        DetClass::Barrier,
    ];

    pub fn name(self) -> &'static str {
        match self {
            DetClass::Car => "car",
            DetClass::Truck => "truck",
            DetClass::Bus => "bus",
            DetClass::Trailer => "trailer",
            DetClass::ConstructionVehicle => "construction_vehicle",
            DetClass::Pedestrian => "pedestrian",
            DetClass::Motorcycle => "motorcycle",
            DetClass::Bicycle => "bicycle",
            DetClass::TrafficCone => "traffic_cone",
            DetClass::Barrier => "barrier",
        }
    }

    pub fn index(self) -> usize {
        DetClass::ALL.iter().position(|c| *c == self).expect("every class is in ALL")
    }

    pub fn from_name(s: &str) -> Option<DetClass> {
        DetClass::ALL.iter().copied().find(|c| c.name() == s)
    }

    /// The devkit's `category_to_detection_name`: official category name → detection class.
    pub fn from_category(category: &str) -> Option<DetClass> {
        Some(match category {
            "movable_object.barrier" => DetClass::Barrier,
            "vehicle.bicycle" => DetClass::Bicycle,
            "vehicle.bus.bendy" | "vehicle.bus.rigid" => DetClass::Bus,
            "vehicle.car" => DetClass::Car,
            "vehicle.construction" => DetClass::ConstructionVehicle,
            "vehicle.motorcycle" => DetClass::Motorcycle,
            "human.pedestrian.adult"
            | "human.pedestrian.child"
            | "human.pedestrian.construction_worker"
            | "human.pedestrian.police_officer" => DetClass::Pedestrian,
            "movable_object.trafficcone" => DetClass::TrafficCone,
            "vehicle.trailer" => DetClass::Trailer,
            "vehicle.truck" => DetClass::Truck,
            _ => return None,
        })
    }

    /// Evaluation range of the `detection_cvpr_2019` config, metres from the ego vehicle.
    pub fn eval_range(self) -> f64 {
        match self {
            DetClass::Car | DetClass::Truck | DetClass::Bus | DetClass::Trailer | DetClass::ConstructionVehicle => 50.0,
            DetClass::Pedestrian | DetClass::Motorcycle | DetClass::Bicycle => 40.0,
            DetClass::TrafficCone | DetClass::Barrier => 30.0,
        }
    }
}

/// The official nuScenes category list (v1.0), with the lidarseg `index` each has in `category.json`.
/// Index 0 is `noise`; 24-31 are the lidarseg "stuff" classes.
pub const NUSCENES_CATEGORIES: [(&str, u8, &str); 32] = [
    ("noise", 0, "Any lidar return that does not correspond to a physical object, such as dust, vapor, noise, fog, raindrops, smoke and reflections."),
    ("animal", 1, "All animals, e.g. cats, rats, dogs, deer, birds."),
    ("human.pedestrian.adult", 2, "Adult subcategory."),
    ("human.pedestrian.child", 3, "Child subcategory."),
    ("human.pedestrian.construction_worker", 4, "Construction worker"),
    ("human.pedestrian.personal_mobility", 5, "A small electric or self-propelled vehicle, e.g. skateboard, segway, or scooters, on which the person typically travels in a upright position. Driver and (if applicable) rider should be included in the bounding box along with the vehicle."),
    ("human.pedestrian.police_officer", 6, "Police officer."),
    ("human.pedestrian.stroller", 7, "Strollers. If a person is in the stroller, include in the annotation."),
    ("human.pedestrian.wheelchair", 8, "Wheelchairs. If a person is in the wheelchair, include in the annotation."),
    ("movable_object.barrier", 9, "Temporary road barrier placed in the scene in order to redirect traffic. Commonly used at construction sites. This includes concrete barrier, metal barrier and water barrier. No fences."),
    ("movable_object.debris", 10, "Movable object that is left on the driveable surface that is too large to be driven over safely, e.g tree branch, full trash bag etc."),
    ("movable_object.pushable_pullable", 11, "Objects that a pedestrian may push or pull. For example dolleys, wheel barrows, garbage-bins, or shopping carts."),
    ("movable_object.trafficcone", 12, "All types of traffic cone."),
    ("static_object.bicycle_rack", 13, "Area or device intended to park or secure the bicycles in a row. It includes all the bikes parked in it and any empty slots that are intended for parking bikes."),
    ("vehicle.bicycle", 14, "Human or electric powered 2-wheeled vehicle designed to travel at lower speeds either on road surface, sidewalks or bike paths."),
    ("vehicle.bus.bendy", 15, "Bendy bus subcategory. Annotate each section of the bendy bus individually."),
    ("vehicle.bus.rigid", 16, "Rigid bus subcategory."),
    ("vehicle.car", 17, "Vehicle designed primarily for personal use, e.g. sedans, hatch-backs, wagons, vans, mini-vans, SUVs and jeeps. If the vehicle is designed to carry more than 10 people use vehicle.bus. If it is primarily designed to haul cargo use vehicle.truck. "),
    ("vehicle.construction", 18, "Vehicles primarily designed for construction. Typically very slow moving or stationary. Cranes and extremities of construction vehicles are only included in annotations if they interfere with traffic. Trucks used to haul rocks or building materials are considered vehicle.truck rather than vehicle.construction."),
    ("vehicle.emergency.ambulance", 19, "All types of ambulances."),
    ("vehicle.emergency.police", 20, "All types of police vehicles including police bicycles and motorcycles."),
    ("vehicle.motorcycle", 21, "Gasoline or electric powered 2-wheeled vehicle designed to move rapidly (at the speed of standard cars) on the road surface. This category includes all motorcycles, vespas and scooters."),
    ("vehicle.trailer", 22, "Any vehicle trailer, both for trucks, cars and bikes."),
    ("vehicle.truck", 23, "Vehicles primarily designed to haul cargo including pick-ups, lorrys, trucks and semi-tractors. Trailers hauled after a semi-tractor should be labeled as vehicle.trailer"),
    ("flat.driveable_surface", 24, "All paved or unpaved surfaces that a car can drive on with no concern of traffic rules."),
    ("flat.other", 25, "All other forms of horizontal ground-level structures that do not belong to any of driveable_surface, curb, sidewalk and terrain. Includes elevated parts of traffic islands, delimiters, rail tracks, stairs with at most 3 steps and larger bodies of water (lakes, rivers)."),
    ("flat.sidewalk", 26, "Sidewalk, pedestrian walkways, bike paths, etc. Part of the ground designated for pedestrians or cyclists. Sidewalks do **not** have to be next to a road."),
    ("flat.terrain", 27, "Natural horizontal surfaces such as ground level horizontal vegetation (< 20 cm tall), grass, rolling hills, soil, sand and gravel."),
    ("static.manmade", 28, "Includes man-made structures but not limited to: buildings, walls, guard rails, fences, poles, drainages, hydrants, flags, banners, street signs, electric circuit boxes, traffic lights, parking meters and stairs with more than 3 steps."),
    ("static.other", 29, "Points in the background that are not distinguishable, or objects that do not match any of the above labels."),
    ("static.vegetation", 30, "Any vegetation in the frame that is higher than the ground, including bushes, plants, potted plants, trees, etc. Only tall grass (> 20cm) is part of this class."),
    ("vehicle.ego", 31, "The vehicle on which the cameras, radar and lidar are mounted, that is sometimes visible at the bottom of the image."),
];

/// The 16 classes of the nuScenes-lidarseg and Panoptic nuScenes challenges by index, with `ignore` at
/// 0 (the devkit's `LidarsegClassMapper.get_coarse2idx`). 1–10 are the panoptic *things*, 11–16 *stuff*.
pub const LIDARSEG_CLASSES: [&str; 17] = [
    "ignore",
    "barrier",
    "bicycle",
    "bus",
    "car",
    "construction_vehicle",
    "motorcycle",
    "pedestrian",
    "traffic_cone",
    "trailer",
    "truck",
    "driveable_surface",
    "other_flat",
    "sidewalk",
    "terrain",
    "manmade",
    "vegetation",
];

/// The challenge's ignore index.
pub const LIDARSEG_IGNORE: u8 = 0;

/// Whether a challenge class (1–16) is a panoptic thing (1–10) rather than stuff (11–16): the devkit's
/// `PanopticClassMapper.get_things` / `get_stuff`.
pub fn lidarseg_is_thing(class: u8) -> bool {
    (1..=10).contains(&class)
}

/// The challenge class (0–16) of a fine category name: the devkit's `get_fine2coarse` merge, with the
/// categories it sends to `ignore` (animal, the rare pedestrian and vehicle kinds, debris,
/// pushable_pullable, bicycle racks, static.other, ego and noise) at 0. `None` for a name that is not
/// a nuScenes category.
pub fn lidarseg_class(category: &str) -> Option<u8> {
    let coarse = match category {
        "noise"
        | "animal"
        | "human.pedestrian.wheelchair"
        | "human.pedestrian.stroller"
        | "human.pedestrian.personal_mobility"
        | "vehicle.emergency.ambulance"
        | "vehicle.emergency.police"
        | "movable_object.pushable_pullable"
        | "movable_object.debris"
        | "static_object.bicycle_rack"
        | "static.other"
        | "vehicle.ego" => "ignore",
        "human.pedestrian.adult"
        | "human.pedestrian.child"
        | "human.pedestrian.police_officer"
        | "human.pedestrian.construction_worker" => "pedestrian",
        "vehicle.car" => "car",
        "vehicle.motorcycle" => "motorcycle",
        "vehicle.bicycle" => "bicycle",
        "vehicle.bus.bendy" | "vehicle.bus.rigid" => "bus",
        "vehicle.truck" => "truck",
        "vehicle.construction" => "construction_vehicle",
        "vehicle.trailer" => "trailer",
        "movable_object.barrier" => "barrier",
        "movable_object.trafficcone" => "traffic_cone",
        "flat.driveable_surface" => "driveable_surface",
        "flat.sidewalk" => "sidewalk",
        "flat.terrain" => "terrain",
        "flat.other" => "other_flat",
        "static.manmade" => "manmade",
        "static.vegetation" => "vegetation",
        _ => return None,
    };
    LIDARSEG_CLASSES.iter().position(|c| *c == coarse).map(|i| i as u8)
}

/// lidarseg index of a category name.
pub fn category_index(name: &str) -> Option<u8> {
    NUSCENES_CATEGORIES.iter().find(|(n, _, _)| *n == name).map(|(_, i, _)| *i)
}

/// The official nuScenes attributes.
pub const NUSCENES_ATTRIBUTES: [(&str, &str); 8] = [
    ("vehicle.moving", "Vehicle is moving."),
    ("vehicle.stopped", "Vehicle, with a driver/rider in/on it, is currently stationary but has an intent to move."),
    ("vehicle.parked", "Vehicle is stationary (usually for longer duration) with no immediate intent to move."),
    ("cycle.with_rider", "There is a rider on the bicycle or motorcycle."),
    ("cycle.without_rider", "There is NO rider on the bicycle or motorcycle."),
    ("pedestrian.sitting_lying_down", "The human is sitting or lying down."),
    ("pedestrian.standing", "The human is standing."),
    ("pedestrian.moving", "The human is moving."),
];

/// nuScenes visibility levels (fraction of the annotation visible in the camera images; here: of the
/// object's surface samples that the LiDAR saw).
pub const NUSCENES_VISIBILITY: [(&str, &str, &str); 4] = [
    ("1", "v0-40", "visibility of whole object is between 0 and 40%"),
    ("2", "v40-60", "visibility of whole object is between 40 and 60%"),
    ("3", "v60-80", "visibility of whole object is between 60 and 80%"),
    ("4", "v80-100", "visibility of whole object is between 80 and 100%"),
];

/// Waymo `Label.Type`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum WaymoType {
    Unknown = 0,
    Vehicle = 1,
    Pedestrian = 2,
    Sign = 3,
    Cyclist = 4,
}

impl WaymoType {
    pub fn from_i32(v: i32) -> Option<WaymoType> {
        Some(match v {
            0 => WaymoType::Unknown,
            1 => WaymoType::Vehicle,
            2 => WaymoType::Pedestrian,
            3 => WaymoType::Sign,
            4 => WaymoType::Cyclist,
            _ => return None,
        })
    }
    /// Waymo's enum spelling (`TYPE_VEHICLE`, ...), used in metric breakdown names.
    pub fn proto_name(self) -> &'static str {
        match self {
            WaymoType::Unknown => "TYPE_UNKNOWN",
            WaymoType::Vehicle => "TYPE_VEHICLE",
            WaymoType::Pedestrian => "TYPE_PEDESTRIAN",
            WaymoType::Sign => "TYPE_SIGN",
            WaymoType::Cyclist => "TYPE_CYCLIST",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn category_mapping_and_indices() {
        assert_eq!(DetClass::from_category("human.pedestrian.police_officer"), Some(DetClass::Pedestrian));
        assert_eq!(DetClass::from_category("human.pedestrian.stroller"), None);
        assert_eq!(DetClass::from_category("vehicle.bus.bendy"), Some(DetClass::Bus));
        for (i, (_, idx, _)) in NUSCENES_CATEGORIES.iter().enumerate() {
            assert_eq!(i as u8, *idx);
        }
        assert_eq!(category_index("vehicle.car"), Some(17));
        for c in DetClass::ALL {
            assert_eq!(DetClass::from_name(c.name()), Some(c));
        }
    }

    /// The devkit's `get_fine2coarse` (nuscenes-devkit 1.2.0, `eval/lidarseg/utils.py`) sends 12 of the
    /// 32 categories to ignore, 4 to pedestrian, 2 to bus and one each to the other 14 classes.
    #[test]
    fn lidarseg_merge_covers_every_category_as_the_devkit() {
        let mut count = [0usize; 17];
        for (name, _, _) in NUSCENES_CATEGORIES {
            count[lidarseg_class(name).unwrap_or_else(|| panic!("{name}")) as usize] += 1;
        }
        let mut expected = [1usize; 17];
        expected[0] = 12;
        expected[3] = 2; // bus
        expected[7] = 4; // pedestrian
        assert_eq!(count, expected);
        assert_eq!(lidarseg_class("flat.other"), Some(12));
        assert_eq!(lidarseg_class("human.pedestrian.stroller"), Some(LIDARSEG_IGNORE));
        assert_eq!(lidarseg_class("vehicle.spaceship"), None);
        assert!(lidarseg_is_thing(10) && !lidarseg_is_thing(11) && !lidarseg_is_thing(0));
    }
}
