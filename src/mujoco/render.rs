//! MuJoCo's own renderer (mjv scene + mjr context) drawing into an offscreen buffer.
//!
//! One [`Renderer`] owns one `mjvScene` and one `mjrContext` on the thread's [`GlContext`]. Each
//! [`Renderer::draw`] puts one simulation, seen from one [`View`], into one rectangle of the
//! offscreen buffer, with an optional two-column text overlay in MuJoCo's font; several draws
//! tile one frame. [`Renderer::read_rgb`] then reads the whole buffer back.
//!
//! The buffer's size and multisampling are read from the model by `mjr_makeContext`, so
//! [`Model::prepare_offscreen`] sets them first, on a model that the renderer then borrows.

use std::ffi::CString;
use std::marker::PhantomData;

use super::data::Data;
use super::error::{catch, install_handlers, MujocoError};
use super::gl::GlContext;
use super::model::Model;
use super::sys;

/// How much rendering work a frame gets.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Quality {
    /// The skybox and shadows (from a 1024² shadow map), no reflections or multisampling.
    Fast,
    /// 4x multisampling, reflections, the skybox and shadows from a 4096² shadow map.
    Full,
}

/// A free camera: it looks at `lookat` from `distance` metres, turned `azimuth` degrees about
/// the vertical and `elevation` degrees up (negative looks down), as `mjvCamera` describes it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct View {
    pub lookat: [f64; 3],
    pub distance: f64,
    pub azimuth: f64,
    pub elevation: f64,
}

/// A rectangle of the offscreen buffer in GL's convention: pixels from the bottom-left corner.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Rect {
    pub left: usize,
    pub bottom: usize,
    pub width: usize,
    pub height: usize,
}

impl Rect {
    fn raw(self) -> sys::mjrRect {
        sys::mjrRect {
            left: self.left as i32,
            bottom: self.bottom as i32,
            width: self.width as i32,
            height: self.height as i32,
        }
    }
}

/// Geoms one scene can hold: the walker has 8 and the floor 1; contacts and decor add a few.
const MAX_GEOM: i32 = 1000;
/// Sides of the shadow map: MuJoCo's default for `full`; a quarter of it (a sixteenth of the
/// pixels to fill) for `fast`, which is still sharp enough for a body a tile shows whole.
const FULL_SHADOW_SIZE: i32 = 4096;
const FAST_SHADOW_SIZE: i32 = 1024;
/// GL's limit on llvmpipe and most GPUs; larger buffers fail inside `mjr_makeContext`.
const MAX_SIDE: usize = 16384;

impl Model {
    /// Sets the offscreen buffer to `width` × `height` pixels and the multisampling that
    /// `quality` asks for; a [`Renderer`] made afterwards uses them.
    pub fn prepare_offscreen(
        &mut self,
        width: usize,
        height: usize,
        quality: Quality,
    ) -> Result<(), MujocoError> {
        if width == 0 || height == 0 || width > MAX_SIDE || height > MAX_SIDE {
            return Err(MujocoError::Engine {
                call: "prepare_offscreen",
                message: format!(
                    "a frame of {width}×{height} pixels is outside 1..={MAX_SIDE} on a side"
                ),
            });
        }
        let m = self.as_ptr() as *mut sys::mjModel;
        // SAFETY: `&mut self` is the only access to the model (no Data or Renderer borrows it
        // now), and these are plain fields that only the renderer reads.
        unsafe {
            (*m).vis.global.offwidth = width as i32;
            (*m).vis.global.offheight = height as i32;
            (*m).vis.quality.offsamples = match quality {
                Quality::Fast => 0,
                Quality::Full => 4,
            };
            (*m).vis.quality.shadowsize = match quality {
                Quality::Fast => FAST_SHADOW_SIZE,
                Quality::Full => FULL_SHADOW_SIZE,
            };
        }
        Ok(())
    }

    /// Index of the first body called `name`, if any.
    pub fn body_id(&self, name: &str) -> Option<usize> {
        let c = CString::new(name).ok()?;
        // SAFETY: the model is valid and the name NUL-terminated; mj_name2id only reads both.
        let id =
            unsafe { sys::mj_name2id(self.as_ptr(), sys::mjtObj_::mjOBJ_BODY as i32, c.as_ptr()) };
        usize::try_from(id).ok()
    }
}

/// A scene and a GL render context for one model, bound to the thread's GL context.
pub struct Renderer<'a> {
    model: &'a Model,
    scene: Box<sys::mjvScene>,
    context: Box<sys::mjrContext>,
    option: sys::mjvOption,
    perturb: sys::mjvPerturb,
    camera: sys::mjvCamera,
    width: usize,
    height: usize,
    /// The GL context must stay current for as long as the renderer lives.
    _gl: PhantomData<&'a GlContext>,
}

impl<'a> Renderer<'a> {
    /// Allocates the scene and the GL resources (textures, the font, the offscreen buffer of
    /// the size set by [`Model::prepare_offscreen`]). `font_scale` is a percentage (100, 150,
    /// 200, ...), as MuJoCo's `mjtFontScale`.
    pub fn new(
        model: &'a Model,
        _gl: &'a GlContext,
        quality: Quality,
        font_scale: i32,
    ) -> Result<Renderer<'a>, MujocoError> {
        install_handlers();
        let vis = &model.raw().vis;
        let (width, height) = (
            vis.global.offwidth.max(0) as usize,
            vis.global.offheight.max(0) as usize,
        );
        // The structs are plain C data that MuJoCo's `default` functions initialise fully;
        // they are zeroed first so no uninitialised byte is ever read.
        // SAFETY: all-zero bytes are a valid value for these C structs (integers, floats,
        // null pointers).
        let mut scene: Box<sys::mjvScene> = Box::new(unsafe { std::mem::zeroed() });
        // SAFETY: as above.
        let mut context: Box<sys::mjrContext> = Box::new(unsafe { std::mem::zeroed() });
        // SAFETY: as above.
        let mut option: sys::mjvOption = unsafe { std::mem::zeroed() };
        // SAFETY: as above.
        let mut perturb: sys::mjvPerturb = unsafe { std::mem::zeroed() };
        // SAFETY: as above.
        let mut camera: sys::mjvCamera = unsafe { std::mem::zeroed() };
        // SAFETY: each pointer is to a live, writable struct of the named type; the default
        // functions only write it.
        unsafe {
            sys::mjv_defaultScene(&mut *scene);
            sys::mjr_defaultContext(&mut *context);
            sys::mjv_defaultOption(&mut option);
            sys::mjv_defaultPerturb(&mut perturb);
            sys::mjv_defaultCamera(&mut camera);
        }
        let m = model.as_ptr();
        let made = catch("mjv_makeScene", || {
            // SAFETY: the model is valid for 'a; the scene was defaulted above.
            unsafe { sys::mjv_makeScene(m, &mut *scene, MAX_GEOM) }
        });
        if let Err(e) = made {
            // SAFETY: freeing a defaulted or partly made scene is what mjv_freeScene is for.
            unsafe { sys::mjv_freeScene(&mut *scene) };
            return Err(e);
        }
        let made = catch("mjr_makeContext", || {
            // SAFETY: the model is valid; a GL context is current on this thread (the caller
            // holds `&GlContext`, which is not Send); the context struct was defaulted.
            unsafe {
                sys::mjr_makeContext(m, &mut *context, font_scale);
                sys::mjr_setBuffer(sys::mjtFramebuffer_::mjFB_OFFSCREEN as i32, &mut *context);
            }
        });
        let made = made.and_then(|()| {
            // mjr_makeContext falls back to the window buffer if it could not make the
            // offscreen one; headless, that is no buffer at all.
            if context.currentBuffer == sys::mjtFramebuffer_::mjFB_OFFSCREEN as i32
                && context.offWidth as usize == width
                && context.offHeight as usize == height
            {
                Ok(())
            } else {
                Err(MujocoError::Engine {
                    call: "mjr_makeContext",
                    message: format!(
                        "no {width}×{height} offscreen buffer (got {}×{})",
                        context.offWidth, context.offHeight
                    ),
                })
            }
        });
        if let Err(e) = made {
            // SAFETY: mjr_freeContext frees whatever part of the context was made; the scene
            // was made above.
            unsafe {
                sys::mjr_freeContext(&mut *context);
                sys::mjv_freeScene(&mut *scene);
            }
            return Err(e);
        }
        // The skybox is one textured box and the shadows one more pass into a small map, so
        // `fast` keeps both; reflections draw the whole scene a second time, so only `full`.
        let full = matches!(quality, Quality::Full) as u8;
        scene.flags[sys::mjtRndFlag_::mjRND_SHADOW as usize] = 1;
        scene.flags[sys::mjtRndFlag_::mjRND_SKYBOX as usize] = 1;
        scene.flags[sys::mjtRndFlag_::mjRND_REFLECTION as usize] = full;
        camera.type_ = sys::mjtCamera_::mjCAMERA_FREE as i32;
        Ok(Renderer {
            model,
            scene,
            context,
            option,
            perturb,
            camera,
            width,
            height,
            _gl: PhantomData,
        })
    }

    /// The width in pixels of `text`'s longest line in the overlay's font (MuJoCo's own
    /// character widths; a character outside ASCII counts as `?`).
    pub fn text_width(&self, text: &str) -> usize {
        text.split('\n')
            .map(|line| {
                line.chars()
                    .map(|c| {
                        let i = if c.is_ascii() && (c as usize) < 127 {
                            c
                        } else {
                            '?'
                        };
                        self.context.charWidth[i as usize].max(0) as usize
                    })
                    .sum::<usize>()
            })
            .max()
            .unwrap_or(0)
    }

    /// The height in pixels of one line of the overlay's font.
    pub fn line_height(&self) -> usize {
        self.context.charHeight.max(0) as usize
    }

    /// The offscreen buffer's size in pixels, `(width, height)`.
    pub fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }

    /// Draws `data` seen from `view` into `viewport`, and `overlay` (left column, right column;
    /// lines separated by `\n`) in its top-left corner.
    pub fn draw(
        &mut self,
        data: &mut Data<'_>,
        view: View,
        viewport: Rect,
        overlay: Option<(&str, &str)>,
    ) -> Result<(), MujocoError> {
        if !std::ptr::eq(data.model(), self.model) {
            return Err(MujocoError::Engine {
                call: "mjv_updateScene",
                message: "the simulation belongs to another model than the renderer".into(),
            });
        }
        if viewport.left + viewport.width > self.width
            || viewport.bottom + viewport.height > self.height
        {
            return Err(MujocoError::Engine {
                call: "mjr_render",
                message: format!(
                    "viewport {viewport:?} lies outside the {}×{} buffer",
                    self.width, self.height
                ),
            });
        }
        let text = overlay.map(|(l, r)| (c_text(l), c_text(r)));
        self.camera.lookat = view.lookat;
        self.camera.distance = view.distance;
        self.camera.azimuth = view.azimuth;
        self.camera.elevation = view.elevation;
        let (m, d) = (self.model.as_ptr(), data.as_mut_ptr());
        let rect = viewport.raw();
        let (scene, context) = (&mut *self.scene, &*self.context);
        let (option, perturb, camera) = (&self.option, &self.perturb, &mut self.camera);
        let result = catch("mjv_updateScene", || {
            // SAFETY: model and data are valid and belong together (checked above); the
            // scene was made for this model; `&mut Data` makes this the only access to the
            // data; option, perturbation and camera are initialised structs.
            unsafe {
                sys::mjv_updateScene(
                    m,
                    d,
                    option,
                    perturb,
                    camera,
                    sys::mjtCatBit_::mjCAT_ALL as i32,
                    scene,
                );
            }
        });
        if result.is_err() {
            // An interrupted call may leave MuJoCo's stack in the data unbalanced.
            data.reset();
            return result;
        }
        catch("mjr_render", || {
            // SAFETY: the GL context is current on this thread (`Renderer` borrows it and
            // neither is Send); the viewport lies inside the offscreen buffer (checked above);
            // the overlay strings are NUL-terminated and outlive the call.
            unsafe {
                sys::mjr_render(rect, scene, context);
                if let Some((l, r)) = &text {
                    sys::mjr_overlay(
                        sys::mjtFont_::mjFONT_SHADOW as i32,
                        sys::mjtGridPos_::mjGRID_TOPLEFT as i32,
                        rect,
                        l.as_ptr(),
                        r.as_ptr(),
                        context,
                    );
                }
            }
        })
    }

    /// Waits until GL has finished drawing (llvmpipe draws lazily), so timings can tell drawing
    /// from reading back.
    pub fn finish(&self) {
        // SAFETY: glFinish on the current context; it has no other precondition.
        unsafe { sys::mjr_finish() }
    }

    /// Reads the whole buffer as RGB bytes, rows from the top, into `out` (`[height, width, 3]`).
    pub fn read_rgb(&self, out: &mut [u8]) -> Result<(), MujocoError> {
        let (w, h) = (self.width, self.height);
        if out.len() != 3 * w * h {
            return Err(MujocoError::Engine {
                call: "mjr_readPixels",
                message: format!(
                    "buffer holds {} bytes, a {w}×{h} frame needs {}",
                    out.len(),
                    3 * w * h
                ),
            });
        }
        let rect = Rect {
            left: 0,
            bottom: 0,
            width: w,
            height: h,
        }
        .raw();
        let context = &*self.context;
        let ptr = out.as_mut_ptr();
        catch("mjr_readPixels", || {
            // SAFETY: `out` has room for exactly 3·w·h bytes, what mjr_readPixels writes for
            // this viewport; no depth is asked for; the GL context is current on this thread.
            unsafe { sys::mjr_readPixels(ptr, std::ptr::null_mut(), rect, context) }
        })?;
        // GL's rows run bottom-up; images run top-down.
        let row = 3 * w;
        for y in 0..h / 2 {
            let (top, bottom) = out.split_at_mut((h - 1 - y) * row);
            top[y * row..(y + 1) * row].swap_with_slice(&mut bottom[..row]);
        }
        Ok(())
    }
}

impl Drop for Renderer<'_> {
    fn drop(&mut self) {
        // SAFETY: both were made in `new` and are freed once; the GL context is still current
        // (it outlives the renderer by the borrow).
        unsafe {
            sys::mjr_freeContext(&mut *self.context);
            sys::mjv_freeScene(&mut *self.scene);
        }
    }
}

/// Overlay text as a C string; a NUL inside (never in walker's own text) is dropped.
fn c_text(s: &str) -> CString {
    CString::new(s.replace('\0', "")).expect("NULs were removed")
}
