//! Serialized `google.protobuf.FileDescriptorSet`s for the Foxglove schemas ghostpoint writes, built in
//! code from `prost_types` descriptor messages (no binary blobs shipped). MCAP's `protobuf` schema
//! encoding stores exactly this: the set of `.proto` files of the message and all its imports,
//! dependencies first (as `protoc --include_imports` emits them), and the schema name is the
//! fully-qualified message name (`foxglove.PointCloud`).
//!
//! File names, packages, field names, numbers and types follow `foxglove/*.proto` (proto3) and the
//! well-known `google/protobuf/{timestamp,duration}.proto`. `SceneEntity` is described with the fields
//! ghostpoint writes (1–6, 8 cubes, 13 texts); its other primitive lists are never set.
use prost::Message;
use prost_types::field_descriptor_proto::{Label, Type};
use prost_types::{
    DescriptorProto, EnumDescriptorProto, EnumValueDescriptorProto, FieldDescriptorProto, FileDescriptorProto, FileDescriptorSet,
};

/// A field: (name, number, type, message/enum type name or "", repeated).
type F = (&'static str, i32, Type, &'static str, bool);

fn camel(name: &str) -> String {
    let mut out = String::new();
    let mut up = false;
    for c in name.chars() {
        if c == '_' {
            up = true;
        } else if up {
            out.extend(c.to_uppercase());
            up = false;
        } else {
            out.push(c);
        }
    }
    out
}

fn message(name: &str, fields: &[F], enums: Vec<EnumDescriptorProto>) -> DescriptorProto {
    DescriptorProto {
        name: Some(name.into()),
        field: fields
            .iter()
            .map(|&(n, num, t, tn, rep)| FieldDescriptorProto {
                name: Some(n.into()),
                number: Some(num),
                label: Some(if rep { Label::Repeated } else { Label::Optional } as i32),
                r#type: Some(t as i32),
                type_name: (!tn.is_empty()).then(|| tn.to_string()),
                json_name: Some(camel(n)),
                ..Default::default()
            })
            .collect(),
        enum_type: enums,
        ..Default::default()
    }
}

fn enumeration(name: &str, values: &[(&str, i32)]) -> EnumDescriptorProto {
    EnumDescriptorProto {
        name: Some(name.into()),
        value: values
            .iter()
            .map(|&(n, v)| EnumValueDescriptorProto { name: Some(n.into()), number: Some(v), ..Default::default() })
            .collect(),
        ..Default::default()
    }
}

fn file(name: &str, package: &str, deps: &[&str], msg: DescriptorProto) -> FileDescriptorProto {
    FileDescriptorProto {
        name: Some(name.into()),
        package: Some(package.into()),
        dependency: deps.iter().map(|d| d.to_string()).collect(),
        message_type: vec![msg],
        syntax: Some("proto3".into()),
        ..Default::default()
    }
}

use Type::{Bool, Bytes, Double, Enum, Fixed32, Int32, Int64, Message as Msg, String as Str};

/// Every file known here, by file name.
fn all_files() -> Vec<FileDescriptorProto> {
    let ts = "google/protobuf/timestamp.proto";
    vec![
        file(
            ts,
            "google.protobuf",
            &[],
            message("Timestamp", &[("seconds", 1, Int64, "", false), ("nanos", 2, Int32, "", false)], vec![]),
        ),
        file(
            "google/protobuf/duration.proto",
            "google.protobuf",
            &[],
            message("Duration", &[("seconds", 1, Int64, "", false), ("nanos", 2, Int32, "", false)], vec![]),
        ),
        file(
            "foxglove/Vector3.proto",
            "foxglove",
            &[],
            message("Vector3", &[("x", 1, Double, "", false), ("y", 2, Double, "", false), ("z", 3, Double, "", false)], vec![]),
        ),
        file(
            "foxglove/Quaternion.proto",
            "foxglove",
            &[],
            message(
                "Quaternion",
                &[
                    ("x", 1, Double, "", false),
                    ("y", 2, Double, "", false),
                    ("z", 3, Double, "", false),
                    ("w", 4, Double, "", false),
                ],
                vec![],
            ),
        ),
        file(
            "foxglove/Pose.proto",
            "foxglove",
            &["foxglove/Quaternion.proto", "foxglove/Vector3.proto"],
            message(
                "Pose",
                &[("position", 1, Msg, ".foxglove.Vector3", false), ("orientation", 2, Msg, ".foxglove.Quaternion", false)],
                vec![],
            ),
        ),
        file(
            "foxglove/PackedElementField.proto",
            "foxglove",
            &[],
            message(
                "PackedElementField",
                &[
                    ("name", 1, Str, "", false),
                    ("offset", 2, Fixed32, "", false),
                    ("type", 3, Enum, ".foxglove.PackedElementField.NumericType", false),
                ],
                vec![enumeration(
                    "NumericType",
                    &[
                        ("UNKNOWN", 0),
                        ("UINT8", 1),
                        ("INT8", 2),
                        ("UINT16", 3),
                        ("INT16", 4),
                        ("UINT32", 5),
                        ("INT32", 6),
                        ("FLOAT32", 7),
                        ("FLOAT64", 8),
                    ],
                )],
            ),
        ),
        file(
            "foxglove/PointCloud.proto",
            "foxglove",
            &["foxglove/PackedElementField.proto", "foxglove/Pose.proto", ts],
            message(
                "PointCloud",
                &[
                    ("timestamp", 1, Msg, ".google.protobuf.Timestamp", false),
                    ("frame_id", 2, Str, "", false),
                    ("pose", 3, Msg, ".foxglove.Pose", false),
                    ("point_stride", 4, Fixed32, "", false),
                    ("fields", 5, Msg, ".foxglove.PackedElementField", true),
                    ("data", 6, Bytes, "", false),
                ],
                vec![],
            ),
        ),
        file(
            "foxglove/Color.proto",
            "foxglove",
            &[],
            message(
                "Color",
                &[
                    ("r", 1, Double, "", false),
                    ("g", 2, Double, "", false),
                    ("b", 3, Double, "", false),
                    ("a", 4, Double, "", false),
                ],
                vec![],
            ),
        ),
        file(
            "foxglove/CubePrimitive.proto",
            "foxglove",
            &["foxglove/Color.proto", "foxglove/Pose.proto", "foxglove/Vector3.proto"],
            message(
                "CubePrimitive",
                &[
                    ("pose", 1, Msg, ".foxglove.Pose", false),
                    ("size", 2, Msg, ".foxglove.Vector3", false),
                    ("color", 3, Msg, ".foxglove.Color", false),
                ],
                vec![],
            ),
        ),
        file(
            "foxglove/TextPrimitive.proto",
            "foxglove",
            &["foxglove/Color.proto", "foxglove/Pose.proto"],
            message(
                "TextPrimitive",
                &[
                    ("pose", 1, Msg, ".foxglove.Pose", false),
                    ("billboard", 2, Bool, "", false),
                    ("font_size", 3, Double, "", false),
                    ("scale_invariant", 4, Bool, "", false),
                    ("color", 5, Msg, ".foxglove.Color", false),
                    ("text", 6, Str, "", false),
                ],
                vec![],
            ),
        ),
        file(
            "foxglove/KeyValuePair.proto",
            "foxglove",
            &[],
            message("KeyValuePair", &[("key", 1, Str, "", false), ("value", 2, Str, "", false)], vec![]),
        ),
        file(
            "foxglove/SceneEntity.proto",
            "foxglove",
            &[
                "foxglove/CubePrimitive.proto",
                "foxglove/KeyValuePair.proto",
                "foxglove/TextPrimitive.proto",
                "google/protobuf/duration.proto",
                ts,
            ],
            message(
                "SceneEntity",
                &[
                    ("timestamp", 1, Msg, ".google.protobuf.Timestamp", false),
                    ("frame_id", 2, Str, "", false),
                    ("id", 3, Str, "", false),
                    ("lifetime", 4, Msg, ".google.protobuf.Duration", false),
                    ("frame_locked", 5, Bool, "", false),
                    ("metadata", 6, Msg, ".foxglove.KeyValuePair", true),
                    ("cubes", 8, Msg, ".foxglove.CubePrimitive", true),
                    ("texts", 13, Msg, ".foxglove.TextPrimitive", true),
                ],
                vec![],
            ),
        ),
        file(
            "foxglove/SceneEntityDeletion.proto",
            "foxglove",
            &[ts],
            message(
                "SceneEntityDeletion",
                &[
                    ("timestamp", 1, Msg, ".google.protobuf.Timestamp", false),
                    ("type", 2, Enum, ".foxglove.SceneEntityDeletion.Type", false),
                    ("id", 3, Str, "", false),
                ],
                vec![enumeration("Type", &[("MATCHING_ID", 0), ("ALL", 1)])],
            ),
        ),
        file(
            "foxglove/SceneUpdate.proto",
            "foxglove",
            &["foxglove/SceneEntity.proto", "foxglove/SceneEntityDeletion.proto"],
            message(
                "SceneUpdate",
                &[
                    ("deletions", 1, Msg, ".foxglove.SceneEntityDeletion", true),
                    ("entities", 2, Msg, ".foxglove.SceneEntity", true),
                ],
                vec![],
            ),
        ),
    ]
}

/// The descriptor set of `root_file` and its imports, dependencies first.
pub fn file_descriptor_set(root_file: &str) -> FileDescriptorSet {
    let files = all_files();
    let mut order: Vec<FileDescriptorProto> = Vec::new();
    fn visit(name: &str, files: &[FileDescriptorProto], order: &mut Vec<FileDescriptorProto>) {
        if order.iter().any(|f| f.name.as_deref() == Some(name)) {
            return;
        }
        if let Some(f) = files.iter().find(|f| f.name.as_deref() == Some(name)) {
            for d in &f.dependency {
                visit(d, files, order);
            }
            order.push(f.clone());
        }
    }
    visit(root_file, &files, &mut order);
    FileDescriptorSet { file: order }
}

/// Serialized descriptor set for `foxglove.PointCloud`.
pub fn point_cloud_schema() -> Vec<u8> {
    file_descriptor_set("foxglove/PointCloud.proto").encode_to_vec()
}

/// Serialized descriptor set for `foxglove.SceneUpdate`.
pub fn scene_update_schema() -> Vec<u8> {
    file_descriptor_set("foxglove/SceneUpdate.proto").encode_to_vec()
}

/// Find a message descriptor by fully-qualified name (`foxglove.PointCloud`) in a serialized set.
pub fn find_message(set: &[u8], full_name: &str) -> Option<DescriptorProto> {
    let set = FileDescriptorSet::decode(set).ok()?;
    let (pkg, name) = full_name.rsplit_once('.')?;
    set.file
        .iter()
        .filter(|f| f.package.as_deref() == Some(pkg))
        .flat_map(|f| f.message_type.iter())
        .find(|m| m.name.as_deref() == Some(name))
        .cloned()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sets_are_closed_over_imports_and_ordered() {
        for root in ["foxglove/PointCloud.proto", "foxglove/SceneUpdate.proto"] {
            let set = file_descriptor_set(root);
            let names: Vec<&str> = set.file.iter().filter_map(|f| f.name.as_deref()).collect();
            assert_eq!(names.last(), Some(&root));
            for (i, f) in set.file.iter().enumerate() {
                for d in &f.dependency {
                    assert!(names[..i].contains(&d.as_str()), "{d} must precede {:?}", f.name);
                }
            }
        }
        let pc = find_message(&point_cloud_schema(), "foxglove.PointCloud").unwrap();
        let stride = pc.field.iter().find(|f| f.name.as_deref() == Some("point_stride")).unwrap();
        assert_eq!((stride.number, stride.r#type), (Some(4), Some(Type::Fixed32 as i32)));
        assert!(find_message(&scene_update_schema(), "foxglove.CubePrimitive").is_some());
    }
}
