//! What the camera sees: the walker model dressed for the eye, and the two camera views.
//!
//! The built-in model is a physics model with no materials or lights, so a rendering of it is
//! grey on grey, and under a tracking camera a uniform floor makes walking look like standing
//! still. [`dressed_builtin`] adds a checker floor, a sky, a light and two body colours by
//! editing the MJCF text; none of these enter the dynamics, which a test checks bit for bit.
//! A user's own model (`env.model`) is rendered as it is.

use crate::env::{ModelText, BUILTIN_MODEL_NAME, BUILTIN_MODEL_XML};
use crate::mujoco::{Data, Model, View};

/// Assets and a light added to the built-in model (textures are procedural: no files).
const ASSETS: &str = r#"<asset>
    <texture name="walker_sky" type="skybox" builtin="gradient" rgb1="0.45 0.62 0.82" rgb2="0.05 0.07 0.12" width="256" height="256"/>
    <texture name="walker_grid" type="2d" builtin="checker" rgb1="0.20 0.27 0.34" rgb2="0.38 0.45 0.52" width="256" height="256" mark="edge" markrgb="0.55 0.6 0.65"/>
    <material name="walker_grid" texture="walker_grid" texrepeat="1 1" texuniform="true" reflectance="0.15"/>
  </asset>
  <worldbody>
    <light name="walker_sun" directional="true" pos="0 -2 6" dir="0.2 0.4 -1" diffuse="0.7 0.7 0.7" specular="0.2 0.2 0.2" castshadow="true"/>"#;

/// The text edits that dress the built-in model: `(anchor, replacement, occurrences)`.
const EDITS: [(&str, &str, usize); 4] = [
    ("<worldbody>", ASSETS, 1),
    (
        r#"name="floor" type="plane""#,
        // White, so the body colour of the default class below does not tint the checker.
        r#"name="floor" type="plane" material="walker_grid" rgba="1 1 1 1""#,
        1,
    ),
    // The default class colours every body; the left leg's three geoms get a second colour.
    (
        r#"<geom conaffinity="0""#,
        r#"<geom rgba="0.85 0.62 0.38 1" conaffinity="0""#,
        1,
    ),
    (
        r#"_left_geom""#,
        r#"_left_geom" rgba="0.62 0.32 0.62 1""#,
        3,
    ),
];

/// The built-in walker's MJCF with a checker floor, sky, light and body colours.
pub(crate) fn dressed_builtin() -> String {
    let mut xml = BUILTIN_MODEL_XML.to_string();
    for (anchor, with, n) in EDITS {
        debug_assert_eq!(xml.matches(anchor).count(), n, "anchor {anchor}");
        xml = xml.replace(anchor, with);
    }
    xml
}

/// The model to render a policy's model with: the dressed built-in walker, or its own MJCF.
pub(crate) fn render_model(text: &ModelText) -> anyhow::Result<Model> {
    Ok(if *text == ModelText::builtin() {
        Model::from_xml_str(&dressed_builtin(), BUILTIN_MODEL_NAME)?
    } else {
        text.compile()?
    })
}

/// Which camera the video uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum CameraKind {
    /// Follows the torso from the side, as Gymnasium's Walker2d default camera: distance 4,
    /// look-at height 1.15, elevation −20°.
    Track,
    /// Follows the torso from further away and lower down: about 5 m of floor in a square
    /// tile, with the whole walker a quarter of the tile's height, centred.
    Wide,
}

impl CameraKind {
    /// The view of `data` (the walker's first coordinate is the torso's x: rootx).
    pub(crate) fn view(self, data: &Data<'_>) -> View {
        match self {
            CameraKind::Track => View {
                lookat: [data.qpos()[0], 0.0, 1.15],
                distance: 4.0,
                azimuth: 90.0,
                elevation: -20.0,
            },
            CameraKind::Wide => View {
                lookat: [data.qpos()[0], 0.0, 0.8],
                distance: 6.5,
                azimuth: 90.0,
                elevation: -10.0,
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_dressing_edit_finds_its_anchor_exactly() {
        for (anchor, _, n) in EDITS {
            assert_eq!(BUILTIN_MODEL_XML.matches(anchor).count(), n, "{anchor}");
        }
    }

    /// The dressing is for the eye only: the same controls give the same trajectory, bit for bit.
    #[test]
    fn the_dressed_model_has_the_same_physics() {
        let plain = Model::from_xml_str(BUILTIN_MODEL_XML, "plain").unwrap();
        let dressed = Model::from_xml_str(&dressed_builtin(), "dressed").unwrap();
        let (mut a, mut b) = (Data::new(&plain).unwrap(), Data::new(&dressed).unwrap());
        for t in 0..400 {
            for (i, (ca, cb)) in a.ctrl_mut().iter_mut().zip(b.ctrl_mut()).enumerate() {
                let u = ((t * 7 + i * 3) as f64 * 0.1).sin();
                (*ca, *cb) = (u, u);
            }
            a.step(1).unwrap();
            b.step(1).unwrap();
        }
        assert_eq!(a.qpos(), b.qpos());
        assert_eq!(a.qvel(), b.qvel());
        assert!(
            a.qpos()[1] < 1.2,
            "the walker moved: the comparison means something"
        );
    }
}
