//! Iris colours for `generate --iris`. The eye textures are generated on the template's
//! UVs (`facerig_core::eyes`); the iris colour is the one choice: the base tone of the
//! iris texture's fibres. Linear RGB, chosen from photographed iris tones converted from
//! sRGB.

use glam::Vec3;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Iris {
    #[default]
    Brown,
    Hazel,
    Green,
    Blue,
    Grey,
}

impl Iris {
    pub const ALL: [Iris; 5] = [Iris::Brown, Iris::Hazel, Iris::Green, Iris::Blue, Iris::Grey];

    pub fn name(self) -> &'static str {
        match self {
            Iris::Brown => "brown",
            Iris::Hazel => "hazel",
            Iris::Green => "green",
            Iris::Blue => "blue",
            Iris::Grey => "grey",
        }
    }

    /// Linear RGB diffuse colour.
    pub fn colour(self) -> Vec3 {
        let srgb = match self {
            Iris::Brown => [0x63, 0x3a, 0x22],
            Iris::Hazel => [0x8e, 0x76, 0x3f],
            Iris::Green => [0x5a, 0x7a, 0x4a],
            Iris::Blue => [0x4a, 0x6f, 0x98],
            Iris::Grey => [0x7d, 0x85, 0x8c],
        };
        Vec3::from_array(srgb.map(|c| srgb_to_linear(c as f32 / 255.0)))
    }

    pub fn parse(s: &str) -> Option<Iris> {
        Iris::ALL.into_iter().find(|i| i.name() == s)
    }
}

fn srgb_to_linear(c: f32) -> f32 {
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

/// Sets the rig's iris to `iris`: the `Iris` material reads an iris texture of that
/// colour; an error if the rig has no Iris material.
pub fn set_iris(rig: &mut facerig_core::rig::Rig, iris: Iris) -> Result<(), String> {
    use facerig_core::eyes::{iris_texture, IRIS_TEXTURE};
    let m = rig.materials.iter_mut().find(|m| m.name == "Iris").ok_or("the rig has no Iris material")?;
    m.diffuse = facerig_core::rig::Diffuse::Texture(IRIS_TEXTURE.into());
    let texture = iris_texture(iris.colour());
    match rig.textures.iter_mut().find(|t| t.file == IRIS_TEXTURE) {
        Some(t) => *t = texture,
        None => rig.textures.push(texture),
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colours_are_distinct_and_in_range() {
        for (k, a) in Iris::ALL.iter().enumerate() {
            let c = a.colour();
            assert!(c.min_element() >= 0.0 && c.max_element() <= 1.0);
            assert_eq!(Iris::parse(a.name()), Some(*a));
            for b in &Iris::ALL[k + 1..] {
                assert!(c.distance(b.colour()) > 0.02, "{a:?} vs {b:?}");
            }
        }
        assert_eq!(Iris::parse("purple"), None);
    }
}

#[cfg(test)]
mod default_tests {
    #[test]
    fn the_rig_default_is_brown() {
        // facerig-core's materials() cannot name this crate; keep the two in step.
        let c = super::Iris::Brown.colour();
        let want = facerig_core::rig::DEFAULT_IRIS;
        assert!(c.abs_diff_eq(want, 1.5e-3), "{c}");
    }
}
