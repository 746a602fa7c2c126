//! Which template parts assembly moves, how, and which face region drives them.
//!
//! The subject's skin (`Face` and `HeadNeck`, vertices 0–11247) is what a scan measures;
//! everything after it is a secondary part that assembly recomputes. Each secondary part
//! is driven by the face vertices near it (its drive region): the lids for the eye parts
//! and lashes, the lips and chin for the mouth socket, gums, tongue and teeth.

use facerig_core::Template;
use std::ops::Range;

/// Upper teeth (docs/design.md#part-subranges: 32 shells, upper 17039–19246, lower 19247–21450).
pub const TEETH_UPPER: Range<u32> = 17039..19247;
pub const TEETH_LOWER: Range<u32> = 19247..21451;
/// Sclera vertices of each eyeball (docs/design.md#part-subranges: the iris follows the sclera in each part).
pub const SCLERA: [Range<u32>; 2] = [21451..22221, 23021..23791];

/// Face vertices within this distance (template neutral) of a drive region's parts
/// drive them: the lids and brow-lid fold for the eyes (lashes sit on the lid margin,
/// 1–5 mm away), the lips, cheeks next to them and the chin for the mouth (the lower
/// teeth are 1.5–2.5 cm behind the chin's skin, and jaw motion shows there).
pub const EYE_REGION_RADIUS_CM: f32 = 1.5;
pub const MOUTH_REGION_RADIUS_CM: f32 = 2.5;

#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Region {
    EyeLeft,
    EyeRight,
    Mouth,
}

impl Region {
    pub const ALL: [Region; 3] = [Region::EyeLeft, Region::EyeRight, Region::Mouth];

    pub fn name(self) -> &'static str {
        match self {
            Region::EyeLeft => "eye_left",
            Region::EyeRight => "eye_right",
            Region::Mouth => "mouth",
        }
    }

    pub fn radius_cm(self) -> f32 {
        match self {
            Region::Mouth => MOUTH_REGION_RADIUS_CM,
            _ => EYE_REGION_RADIUS_CM,
        }
    }
}

/// The drive region of each secondary part, by part name.
pub fn region_of_part(name: &str) -> Option<Region> {
    match name {
        "MouthSocket" | "GumsTongue" | "Teeth" => Some(Region::Mouth),
        n if n.ends_with("Left") => Some(Region::EyeLeft),
        n if n.ends_with("Right") => Some(Region::EyeRight),
        _ => None,
    }
}

/// A part that moves as one rigid body (a similarity at the neutral: a subject's eyes
/// and teeth are the template's, placed and sized for the head).
#[derive(Clone, Debug, PartialEq)]
pub struct Body {
    pub name: &'static str,
    pub vertices: Range<u32>,
    /// Whether expression offsets are projected to a rigid motion too. Teeth: yes (the
    /// jaw carries the lower teeth rigidly). Eyeballs: no, the pupil dilations deform
    /// the iris; gaze is the eye joint's rotation, not a blendshape.
    pub rigid_offsets: bool,
    /// Whether the neutral placement may rotate the part. Eyeballs: no; the eye joints
    /// rotate them for gaze about a rest pose that looks straight ahead (+Z), and the
    /// identity modes turn them by up to ~10° as a side effect of moving the sockets.
    pub rotates: bool,
    /// For parts that do not rotate: vertices on a sphere (the sclera) whose centre and
    /// radius place the part (the eye joint pivots about that centre).
    pub sphere: Option<Range<u32>>,
}

pub fn bodies() -> Vec<Body> {
    vec![
        Body { name: "EyeballLeft", vertices: 21451..23021, rigid_offsets: false, rotates: false, sphere: Some(SCLERA[0].clone()) },
        Body { name: "EyeballRight", vertices: 23021..24591, rigid_offsets: false, rotates: false, sphere: Some(SCLERA[1].clone()) },
        Body { name: "TeethUpper", vertices: TEETH_UPPER, rigid_offsets: true, rotates: true, sphere: None },
        Body { name: "TeethLower", vertices: TEETH_LOWER, rigid_offsets: true, rotates: true, sphere: None },
    ]
}

/// The skin (what a scan measures) and the secondary range, checked against the
/// template's parts so a different template fails loudly instead of silently.
pub fn skin_range(template: &Template) -> Result<Range<u32>, String> {
    let face = template.part("Face").ok_or("the template has no Face part")?;
    let head = template.part("HeadNeck").ok_or("the template has no HeadNeck part")?;
    if face.vertices.start != 0 || head.vertices.start != face.vertices.end {
        return Err("Face and HeadNeck are not the leading vertex ranges".into());
    }
    let teeth = template.part("Teeth").ok_or("the template has no Teeth part")?;
    if teeth.vertices != (TEETH_UPPER.start..TEETH_LOWER.end) {
        return Err(format!("Teeth are vertices {:?}, assembly expects {:?}", teeth.vertices, TEETH_UPPER.start..TEETH_LOWER.end));
    }
    for (b, name) in bodies().iter().zip(["EyeballLeft", "EyeballRight"]) {
        let p = template.part(name).ok_or_else(|| format!("the template has no {name} part"))?;
        if p.vertices != b.vertices {
            return Err(format!("{name} is vertices {:?}, assembly expects {:?}", p.vertices, b.vertices));
        }
    }
    Ok(0..head.vertices.end)
}
