//! A small URDF reader: enough of the format to describe serial chains of revolute and fixed
//! joints (arms, fingers). Links carry no data we need beyond their names; inertia, geometry and
//! visuals are ignored.

use nalgebra::{Isometry3, Translation3, Unit, UnitQuaternion, Vector3};
use std::path::{Path, PathBuf};

/// A URDF problem, naming the file, the element and the reason.
#[derive(Debug, thiserror::Error)]
pub enum UrdfError {
    /// The file could not be read.
    #[error("cannot read URDF {file}: {source}")]
    Read {
        file: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The text is not well-formed XML.
    #[error("{file}: not valid XML: {reason}")]
    Xml { file: PathBuf, reason: String },
    /// A required attribute is absent.
    #[error("{file}: {element}: missing attribute `{attribute}`")]
    MissingAttribute { file: PathBuf, element: String, attribute: &'static str },
    /// A required child element is absent.
    #[error("{file}: {element}: missing element <{child}>")]
    MissingElement { file: PathBuf, element: String, child: &'static str },
    /// An attribute that should hold numbers does not.
    #[error("{file}: {element}: attribute `{attribute}`: bad number(s) `{value}`")]
    BadNumber { file: PathBuf, element: String, attribute: &'static str, value: String },
    /// A value parsed but makes no sense (unsupported joint type, zero axis, lower > upper, ...).
    #[error("{file}: {element}: {reason}")]
    Invalid { file: PathBuf, element: String, reason: String },
    /// There is no chain of joints from `root` to `tip`.
    #[error("{file}: no joint chain from link `{root}` to link `{tip}`: {reason}")]
    ChainBroken { file: PathBuf, root: String, tip: String, reason: String },
    /// A chain or model has the wrong number of movable joints.
    #[error("{file}: {what}: expected {expected} revolute joints, found {found}")]
    WrongJointCount { file: PathBuf, what: String, expected: usize, found: usize },
}

/// What a joint does; only the kinds serial chains here need.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum JointKind {
    /// Rotates about `axis` within `limits_rad`.
    Revolute,
    /// Rigidly attaches the child to the parent.
    Fixed,
}

/// One `<joint>` element.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct UrdfJoint {
    pub name: String,
    pub kind: JointKind,
    pub parent: String,
    pub child: String,
    /// `<origin xyz>`: translation of the joint frame in the parent link frame.
    pub origin_xyz_m: [f64; 3],
    /// `<origin rpy>`: fixed-axis roll, pitch, yaw of the joint frame in the parent link frame.
    pub origin_rpy_rad: [f64; 3],
    /// Rotation axis in the joint frame (unit length; +x when the file gives none).
    pub axis: Unit<Vector3<f64>>,
    /// `(lower, upper)` for revolute joints; `None` for fixed ones.
    pub limits_rad: Option<(f64, f64)>,
}

impl UrdfJoint {
    /// `parent_from_joint`: the joint frame at zero position, in the parent link frame.
    pub(crate) fn parent_from_joint(&self) -> Isometry3<f64> {
        let [x, y, z] = self.origin_xyz_m;
        let [roll, pitch, yaw] = self.origin_rpy_rad;
        // URDF rpy is extrinsic x-y-z, which is what nalgebra's euler constructor builds.
        Isometry3::from_parts(Translation3::new(x, y, z), UnitQuaternion::from_euler_angles(roll, pitch, yaw))
    }
}

/// A parsed URDF: its joints in file order, and the file it came from (for errors).
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct UrdfModel {
    pub name: String,
    pub file: PathBuf,
    pub links: Vec<String>,
    pub joints: Vec<UrdfJoint>,
}

impl UrdfModel {
    /// Read and parse a URDF file.
    pub fn load(file: &Path) -> Result<UrdfModel, UrdfError> {
        let text =
            std::fs::read_to_string(file).map_err(|source| UrdfError::Read { file: file.to_path_buf(), source })?;
        UrdfModel::parse(&text, file)
    }

    /// Parse URDF text; `file` only labels errors.
    pub fn parse(text: &str, file: &Path) -> Result<UrdfModel, UrdfError> {
        let doc = roxmltree::Document::parse(text)
            .map_err(|e| UrdfError::Xml { file: file.to_path_buf(), reason: e.to_string() })?;
        let cx = Context { doc: &doc, file };
        let robot = doc.root_element();
        if !robot.has_tag_name("robot") {
            return Err(cx.invalid(robot, "root element must be <robot>"));
        }
        let name = robot.attribute("name").unwrap_or_default().to_string();
        let mut links = Vec::new();
        let mut joints = Vec::new();
        for node in robot.children().filter(|n| n.is_element()) {
            match node.tag_name().name() {
                "link" => links.push(cx.attr(node, "name")?.to_string()),
                "joint" => joints.push(cx.joint(node)?),
                _ => {}
            }
        }
        for j in &joints {
            for link in [&j.parent, &j.child] {
                if !links.contains(link) {
                    return Err(UrdfError::Invalid {
                        file: file.to_path_buf(),
                        element: format!("joint `{}`", j.name),
                        reason: format!("refers to link `{link}`, which is not declared"),
                    });
                }
            }
        }
        Ok(UrdfModel { name, file: file.to_path_buf(), links, joints })
    }

    /// The joint called `name`, if any.
    #[cfg(test)]
    pub fn joint(&self, name: &str) -> Option<&UrdfJoint> {
        self.joints.iter().find(|j| j.name == name)
    }

    /// The joints from link `root` down to link `tip`, in order from the root.
    pub fn chain(&self, root: &str, tip: &str) -> Result<Vec<&UrdfJoint>, UrdfError> {
        let broken = |reason: String| UrdfError::ChainBroken {
            file: self.file.clone(),
            root: root.to_string(),
            tip: tip.to_string(),
            reason,
        };
        for link in [root, tip] {
            if !self.links.iter().any(|l| l == link) {
                return Err(broken(format!("link `{link}` is not declared")));
            }
        }
        let mut chain = Vec::new();
        let mut link = tip;
        // Walking up from the tip visits each joint at most once unless the file has a cycle.
        while link != root {
            let mut parents = self.joints.iter().filter(|j| j.child == link);
            let joint = parents.next().ok_or_else(|| broken(format!("link `{link}` has no parent joint")))?;
            if parents.next().is_some() {
                return Err(broken(format!("link `{link}` has more than one parent joint")));
            }
            if chain.len() >= self.joints.len() {
                return Err(broken("the joints form a cycle".to_string()));
            }
            chain.push(joint);
            link = &joint.parent;
        }
        chain.reverse();
        Ok(chain)
    }
}

/// The document being parsed, to locate elements in error messages.
struct Context<'d, 'input> {
    doc: &'d roxmltree::Document<'input>,
    file: &'d Path,
}

impl Context<'_, '_> {
    /// "joint `elbow` (line 12)", or "<origin> of joint `elbow` (line 13)".
    fn describe(&self, node: roxmltree::Node) -> String {
        let line = self.doc.text_pos_at(node.range().start).row;
        let tag = node.tag_name().name();
        let named = |n: roxmltree::Node| n.attribute("name").map(|name| format!("{} `{name}`", n.tag_name().name()));
        match (named(node), node.parent_element().and_then(named)) {
            (Some(own), _) => format!("{own} (line {line})"),
            (None, Some(parent)) => format!("<{tag}> of {parent} (line {line})"),
            (None, None) => format!("<{tag}> (line {line})"),
        }
    }

    fn invalid(&self, node: roxmltree::Node, reason: impl Into<String>) -> UrdfError {
        UrdfError::Invalid { file: self.file.to_path_buf(), element: self.describe(node), reason: reason.into() }
    }

    fn attr<'a>(&self, node: roxmltree::Node<'a, '_>, attribute: &'static str) -> Result<&'a str, UrdfError> {
        node.attribute(attribute).ok_or_else(|| UrdfError::MissingAttribute {
            file: self.file.to_path_buf(),
            element: self.describe(node),
            attribute,
        })
    }

    fn child<'a, 'i>(&self, node: roxmltree::Node<'a, 'i>, tag: &str) -> Option<roxmltree::Node<'a, 'i>> {
        node.children().find(|n| n.has_tag_name(tag))
    }

    fn required_child<'a, 'i>(
        &self,
        node: roxmltree::Node<'a, 'i>,
        child: &'static str,
    ) -> Result<roxmltree::Node<'a, 'i>, UrdfError> {
        self.child(node, child).ok_or_else(|| UrdfError::MissingElement {
            file: self.file.to_path_buf(),
            element: self.describe(node),
            child,
        })
    }

    fn bad_number(&self, node: roxmltree::Node, attribute: &'static str, value: &str) -> UrdfError {
        UrdfError::BadNumber {
            file: self.file.to_path_buf(),
            element: self.describe(node),
            attribute,
            value: value.to_string(),
        }
    }

    fn number(&self, node: roxmltree::Node, attribute: &'static str) -> Result<f64, UrdfError> {
        let text = self.attr(node, attribute)?;
        match text.trim().parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            _ => Err(self.bad_number(node, attribute, text)),
        }
    }

    /// Three space-separated finite numbers, or `default` when the attribute is absent.
    fn vector3(
        &self,
        node: roxmltree::Node,
        attribute: &'static str,
        default: [f64; 3],
    ) -> Result<[f64; 3], UrdfError> {
        let Some(text) = node.attribute(attribute) else {
            return Ok(default);
        };
        let mut out = [0.0; 3];
        let mut parts = text.split_whitespace();
        for slot in &mut out {
            *slot = parts
                .next()
                .and_then(|p| p.parse::<f64>().ok())
                .filter(|v| v.is_finite())
                .ok_or_else(|| self.bad_number(node, attribute, text))?;
        }
        if parts.next().is_some() {
            return Err(self.bad_number(node, attribute, text));
        }
        Ok(out)
    }

    fn joint(&self, node: roxmltree::Node) -> Result<UrdfJoint, UrdfError> {
        let name = self.attr(node, "name")?.to_string();
        let kind = match self.attr(node, "type")? {
            "revolute" => JointKind::Revolute,
            "fixed" => JointKind::Fixed,
            other => {
                return Err(self.invalid(node, format!("unsupported joint type `{other}` (use revolute or fixed)")));
            }
        };
        let parent = self.attr(self.required_child(node, "parent")?, "link")?.to_string();
        let child = self.attr(self.required_child(node, "child")?, "link")?.to_string();
        let (origin_xyz_m, origin_rpy_rad) = match self.child(node, "origin") {
            Some(origin) => (self.vector3(origin, "xyz", [0.0; 3])?, self.vector3(origin, "rpy", [0.0; 3])?),
            None => ([0.0; 3], [0.0; 3]),
        };
        let axis = match self.child(node, "axis") {
            Some(axis_node) => {
                let [x, y, z] = self.vector3(axis_node, "xyz", [1.0, 0.0, 0.0])?;
                Unit::try_new(Vector3::new(x, y, z), 1e-9)
                    .ok_or_else(|| self.invalid(axis_node, "axis must not be zero"))?
            }
            None => Vector3::x_axis(),
        };
        let limits_rad = match kind {
            JointKind::Fixed => None,
            JointKind::Revolute => {
                let limit = self.required_child(node, "limit")?;
                let lower = self.number(limit, "lower")?;
                let upper = self.number(limit, "upper")?;
                if lower > upper {
                    return Err(self.invalid(limit, format!("lower {lower} is above upper {upper}")));
                }
                Some((lower, upper))
            }
        };
        Ok(UrdfJoint { name, kind, parent, child, origin_xyz_m, origin_rpy_rad, axis, limits_rad })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TWO_LINK: &str = r#"<?xml version="1.0"?>
<robot name="two">
  <link name="base"/>
  <link name="upper"/>
  <link name="tip"/>
  <link name="spare"/>
  <joint name="shoulder" type="revolute">
    <parent link="base"/><child link="upper"/>
    <origin xyz="0 0 0.1" rpy="0 0 1.5707963267948966"/>
    <axis xyz="0 0 2"/>
    <limit lower="-1" upper="1" effort="10" velocity="2"/>
  </joint>
  <joint name="tip_joint" type="fixed">
    <parent link="upper"/><child link="tip"/>
    <origin xyz="0.3 0 0"/>
  </joint>
</robot>"#;

    fn parse(text: &str) -> Result<UrdfModel, UrdfError> {
        UrdfModel::parse(text, Path::new("test.urdf"))
    }

    #[test]
    fn parses_joints_and_chain() {
        let model = parse(TWO_LINK).unwrap();
        assert_eq!(model.name, "two");
        assert_eq!(model.joints.len(), 2);
        let shoulder = model.joint("shoulder").unwrap();
        assert_eq!(shoulder.kind, JointKind::Revolute);
        assert_eq!(shoulder.limits_rad, Some((-1.0, 1.0)));
        assert!((shoulder.axis.z - 1.0).abs() < 1e-12, "axis is normalised");
        let p = shoulder.parent_from_joint() * nalgebra::Point3::new(1.0, 0.0, 0.0);
        assert!((p - nalgebra::Point3::new(0.0, 1.0, 0.1)).norm() < 1e-12, "yaw rotates x onto y");
        let chain = model.chain("base", "tip").unwrap();
        let names: Vec<&str> = chain.iter().map(|j| j.name.as_str()).collect();
        assert_eq!(names, ["shoulder", "tip_joint"]);
        assert!(model.chain("base", "base").unwrap().is_empty());
    }

    #[test]
    fn broken_chain_is_reported() {
        let model = parse(TWO_LINK).unwrap();
        let err = model.chain("base", "spare").unwrap_err();
        assert!(matches!(err, UrdfError::ChainBroken { .. }));
        assert!(err.to_string().contains("`spare` has no parent joint"), "{err}");
        assert!(matches!(model.chain("base", "nowhere"), Err(UrdfError::ChainBroken { .. })));
    }

    #[test]
    fn errors_name_file_element_and_reason() {
        let missing = TWO_LINK.replace(r#"lower="-1" "#, "");
        let err = parse(&missing).unwrap_err();
        let text = err.to_string();
        assert!(matches!(err, UrdfError::MissingAttribute { attribute: "lower", .. }), "{text}");
        assert!(text.contains("test.urdf") && text.contains("joint `shoulder`"), "{text}");

        let bad = TWO_LINK.replace(r#"xyz="0.3 0 0""#, r#"xyz="0.3 zero 0""#);
        let err = parse(&bad).unwrap_err();
        assert!(matches!(err, UrdfError::BadNumber { attribute: "xyz", .. }), "{err}");
        assert!(err.to_string().contains("<origin> of joint `tip_joint`"), "{err}");

        let prismatic = TWO_LINK.replace(r#"type="fixed""#, r#"type="prismatic""#);
        assert!(matches!(parse(&prismatic), Err(UrdfError::Invalid { .. })));

        let no_limit = TWO_LINK.replace(r#"<limit lower="-1" upper="1" effort="10" velocity="2"/>"#, "");
        assert!(matches!(parse(&no_limit), Err(UrdfError::MissingElement { child: "limit", .. })));

        let zero_axis = TWO_LINK.replace(r#"<axis xyz="0 0 2"/>"#, r#"<axis xyz="0 0 0"/>"#);
        assert!(matches!(parse(&zero_axis), Err(UrdfError::Invalid { .. })));

        let undeclared = TWO_LINK.replace(r#"<child link="tip"/>"#, r#"<child link="ghost"/>"#);
        assert!(matches!(parse(&undeclared), Err(UrdfError::Invalid { .. })));

        assert!(matches!(parse("<robot"), Err(UrdfError::Xml { .. })));
    }

    #[test]
    fn missing_file_names_the_path() {
        let err = UrdfModel::load(Path::new("/nonexistent/arm.urdf")).unwrap_err();
        assert!(err.to_string().contains("/nonexistent/arm.urdf"));
    }
}
