//! Headless OpenGL for MuJoCo's renderer: a surfaceless EGL context, or OSMesa as the fallback.
//!
//! Nothing here is linked: the GL library is opened with `dlopen` (through `libloading`) the
//! first time a context is asked for, so walker builds and trains on a machine without any GL
//! library, and only `walker render` needs one. The library stays loaded for the rest of the
//! process, because MuJoCo's GL loader (GLAD, run by `mjr_makeContext`) keeps the function
//! pointers it found in it.
//!
//! How MuJoCo finds GL: `mjr_makeContext` looks for `eglGetProcAddress` or
//! `OSMesaGetProcAddress` in the libraries already loaded into the process (it walks them with
//! `dl_iterate_phdr`, matching `libEGL.so*` and `libOSMesa.so*`), so a context made here, current
//! on the calling thread, is all it needs. Because both could match, at most one of the two
//! libraries is ever loaded: the automatic choice falls back to OSMesa only when libEGL cannot be
//! opened at all.
//!
//! A [`GlContext`] is current on the thread that made it and is neither `Send` nor `Sync`, so
//! every renderer that borrows it runs on that thread.

use std::ffi::{c_char, c_int, c_uint, c_void};
use std::marker::PhantomData;
use std::sync::OnceLock;

use super::error::MujocoError;

/// The apt packages that provide both backends at run time (Debian 12).
pub const GL_PACKAGES: &str = "libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6";

/// Which headless GL platform to use (`--gl`, or `MUJOCO_GL` as Gymnasium users know it).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GlBackend {
    /// EGL on Mesa's surfaceless platform (llvmpipe without a GPU).
    Egl,
    /// Mesa's off-screen software renderer.
    OsMesa,
}

impl GlBackend {
    /// Parses `egl` or `osmesa` (any case), the values `MUJOCO_GL` takes for headless use.
    pub fn parse(s: &str) -> Option<GlBackend> {
        match s.to_ascii_lowercase().as_str() {
            "egl" => Some(GlBackend::Egl),
            "osmesa" => Some(GlBackend::OsMesa),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            GlBackend::Egl => "EGL",
            GlBackend::OsMesa => "OSMesa",
        }
    }

    /// The shared library opened for this backend.
    pub fn library(self) -> &'static str {
        match self {
            GlBackend::Egl => "libEGL.so.1",
            GlBackend::OsMesa => "libOSMesa.so.8",
        }
    }

    /// The apt packages this backend needs at run time.
    pub fn packages(self) -> &'static str {
        match self {
            GlBackend::Egl => "libegl1 libegl-mesa0 libgl1-mesa-dri",
            GlBackend::OsMesa => "libosmesa6",
        }
    }
}

// EGL 1.5 and EGL_MESA_platform_surfaceless constants (Khronos eglplatform.h / egl.h).
type EglDisplay = *mut c_void;
type EglConfig = *mut c_void;
type EglContextHandle = *mut c_void;
type EglBoolean = c_uint;
type EglInt = i32;
const EGL_NONE: EglInt = 0x3038;
const EGL_RED_SIZE: EglInt = 0x3024;
const EGL_GREEN_SIZE: EglInt = 0x3023;
const EGL_BLUE_SIZE: EglInt = 0x3022;
const EGL_ALPHA_SIZE: EglInt = 0x3021;
const EGL_DEPTH_SIZE: EglInt = 0x3025;
const EGL_STENCIL_SIZE: EglInt = 0x3026;
const EGL_SURFACE_TYPE: EglInt = 0x3033;
const EGL_PBUFFER_BIT: EglInt = 0x0001;
const EGL_RENDERABLE_TYPE: EglInt = 0x3040;
const EGL_OPENGL_BIT: EglInt = 0x0008;
const EGL_OPENGL_API: c_uint = 0x30A2;
const EGL_PLATFORM_SURFACELESS_MESA: c_uint = 0x31DD;

/// The EGL entry points walker calls (the GL functions themselves GLAD finds).
#[derive(Clone, Copy)]
struct EglApi {
    get_proc_address: unsafe extern "C" fn(*const c_char) -> *mut c_void,
    get_display: unsafe extern "C" fn(*mut c_void) -> EglDisplay,
    initialize: unsafe extern "C" fn(EglDisplay, *mut EglInt, *mut EglInt) -> EglBoolean,
    choose_config: unsafe extern "C" fn(
        EglDisplay,
        *const EglInt,
        *mut EglConfig,
        EglInt,
        *mut EglInt,
    ) -> EglBoolean,
    bind_api: unsafe extern "C" fn(c_uint) -> EglBoolean,
    create_context: unsafe extern "C" fn(
        EglDisplay,
        EglConfig,
        EglContextHandle,
        *const EglInt,
    ) -> EglContextHandle,
    make_current:
        unsafe extern "C" fn(EglDisplay, *mut c_void, *mut c_void, EglContextHandle) -> EglBoolean,
    destroy_context: unsafe extern "C" fn(EglDisplay, EglContextHandle) -> EglBoolean,
    terminate: unsafe extern "C" fn(EglDisplay) -> EglBoolean,
    get_error: unsafe extern "C" fn() -> EglInt,
}

type OsMesaHandle = *mut c_void;
const OSMESA_RGBA: c_uint = 0x1908;
const GL_UNSIGNED_BYTE: c_uint = 0x1401;

/// The OSMesa entry points walker calls.
#[derive(Clone, Copy)]
struct OsMesaApi {
    create_context_ext:
        unsafe extern "C" fn(c_uint, c_int, c_int, c_int, OsMesaHandle) -> OsMesaHandle,
    make_current: unsafe extern "C" fn(OsMesaHandle, *mut c_void, c_uint, c_int, c_int) -> u8,
    destroy_context: unsafe extern "C" fn(OsMesaHandle),
}

/// A loaded library and the entry points read from it. Only ever stored in a `static`, so the
/// library is never unloaded and the pointers stay valid for the life of the process.
struct Loaded<T> {
    api: T,
    _lib: libloading::Library,
}

/// Opens `file` and reads the entry points `resolve` asks for; one error line on failure.
fn open<T>(
    file: &str,
    resolve: impl FnOnce(&libloading::Library) -> Result<T, libloading::Error>,
) -> Result<Loaded<T>, String> {
    // SAFETY: loading a system GL library runs its initialisers, which have no preconditions;
    // libEGL and libOSMesa are ordinary shared libraries meant to be opened at run time.
    let lib = unsafe { libloading::Library::new(file) }.map_err(|e| one_line(&e))?;
    let api = resolve(&lib).map_err(|e| one_line(&e))?;
    Ok(Loaded { api, _lib: lib })
}

/// The error and its sources on one line (libloading puts dlerror's text in the source).
fn one_line(e: &dyn std::error::Error) -> String {
    let mut text = e.to_string();
    let mut source = e.source();
    while let Some(s) = source {
        text = format!("{text}: {s}");
        source = s.source();
    }
    text.replace('\n', " ")
}

fn load_egl(file: &str) -> Result<Loaded<EglApi>, String> {
    open(file, |lib| {
        // SAFETY: each name is an EGL 1.4 core function whose C prototype (Khronos egl.h) is
        // the function-pointer type it is read as. The copies outlive the `Symbol`s but not the
        // library, which `Loaded` keeps.
        unsafe {
            Ok(EglApi {
                get_proc_address: *lib.get(b"eglGetProcAddress\0")?,
                get_display: *lib.get(b"eglGetDisplay\0")?,
                initialize: *lib.get(b"eglInitialize\0")?,
                choose_config: *lib.get(b"eglChooseConfig\0")?,
                bind_api: *lib.get(b"eglBindAPI\0")?,
                create_context: *lib.get(b"eglCreateContext\0")?,
                make_current: *lib.get(b"eglMakeCurrent\0")?,
                destroy_context: *lib.get(b"eglDestroyContext\0")?,
                terminate: *lib.get(b"eglTerminate\0")?,
                get_error: *lib.get(b"eglGetError\0")?,
            })
        }
    })
}

fn load_osmesa(file: &str) -> Result<Loaded<OsMesaApi>, String> {
    open(file, |lib| {
        // SAFETY: as in `load_egl`, with the prototypes of Mesa's GL/osmesa.h.
        unsafe {
            Ok(OsMesaApi {
                create_context_ext: *lib.get(b"OSMesaCreateContextExt\0")?,
                make_current: *lib.get(b"OSMesaMakeCurrent\0")?,
                destroy_context: *lib.get(b"OSMesaDestroyContext\0")?,
            })
        }
    })
}

// SAFETY: the API structs hold only function pointers into a library that is never unloaded;
// EGL and OSMesa functions may be called from any thread (each context is current on one).
unsafe impl Send for Loaded<EglApi> {}
// SAFETY: as above; calling through `&Loaded` mutates nothing in Rust.
unsafe impl Sync for Loaded<EglApi> {}
// SAFETY: as for EGL.
unsafe impl Send for Loaded<OsMesaApi> {}
// SAFETY: as for EGL.
unsafe impl Sync for Loaded<OsMesaApi> {}

static EGL: OnceLock<Result<Loaded<EglApi>, String>> = OnceLock::new();
static OSMESA: OnceLock<Result<Loaded<OsMesaApi>, String>> = OnceLock::new();

/// The library file to open: `WALKER_GL_LIBRARY` overrides the backend's usual soname (for
/// unusual installs, and so tests can stand in a missing library).
fn library_file(backend: GlBackend) -> String {
    std::env::var("WALKER_GL_LIBRARY").unwrap_or_else(|_| backend.library().to_string())
}

fn egl() -> Result<&'static EglApi, String> {
    match EGL.get_or_init(|| load_egl(&library_file(GlBackend::Egl))) {
        Ok(l) => Ok(&l.api),
        Err(e) => Err(e.clone()),
    }
}

fn osmesa() -> Result<&'static OsMesaApi, String> {
    match OSMESA.get_or_init(|| load_osmesa(&library_file(GlBackend::OsMesa))) {
        Ok(l) => Ok(&l.api),
        Err(e) => Err(e.clone()),
    }
}

enum Inner {
    Egl {
        api: &'static EglApi,
        display: EglDisplay,
        context: EglContextHandle,
    },
    OsMesa {
        api: &'static OsMesaApi,
        context: OsMesaHandle,
        /// The context's default framebuffer; MuJoCo renders into its own offscreen one, so a
        /// token size is enough. It must outlive the context.
        _buffer: Box<[u8]>,
    },
}

/// A headless OpenGL context, current on the thread that made it until dropped.
pub struct GlContext {
    inner: Inner,
    /// GL contexts are bound to one thread: not `Send`, not `Sync`.
    _thread_bound: PhantomData<*const ()>,
}

/// The side of OSMesa's token default framebuffer.
const OSMESA_SIDE: c_int = 16;

impl GlContext {
    /// Makes a context with `backend`, or with EGL and then OSMesa when `None`.
    pub fn new(backend: Option<GlBackend>) -> Result<GlContext, MujocoError> {
        match backend {
            Some(GlBackend::Egl) => Self::egl(egl().map_err(|e| missing(GlBackend::Egl, e))?),
            Some(GlBackend::OsMesa) => {
                Self::osmesa(osmesa().map_err(|e| missing(GlBackend::OsMesa, e))?)
            }
            None => match egl() {
                Ok(api) => Self::egl(api),
                // libEGL is absent: OSMesa can be loaded without two GL platforms in the process.
                Err(egl_err) => match osmesa() {
                    Ok(api) => Self::osmesa(api),
                    Err(os_err) => Err(MujocoError::GlMissing {
                        tried: format!(
                            "no headless OpenGL library: EGL: {egl_err}; OSMesa: {os_err}"
                        ),
                        packages: GL_PACKAGES,
                    }),
                },
            },
        }
    }

    /// The backend in use.
    pub fn backend(&self) -> GlBackend {
        match self.inner {
            Inner::Egl { .. } => GlBackend::Egl,
            Inner::OsMesa { .. } => GlBackend::OsMesa,
        }
    }

    fn egl(api: &'static EglApi) -> Result<GlContext, MujocoError> {
        let fail = |what: &str| -> MujocoError {
            // SAFETY: eglGetError only reads the calling thread's last EGL error.
            let code = unsafe { (api.get_error)() };
            MujocoError::GlContext {
                backend: "EGL",
                message: format!("{what} failed (EGL error {code:#06x})"),
                hint: "; try --gl osmesa",
            }
        };
        let display = {
            let name = c"eglGetPlatformDisplayEXT";
            // SAFETY: `name` is NUL-terminated; eglGetProcAddress returns null or a pointer to
            // the named extension function.
            let f = unsafe { (api.get_proc_address)(name.as_ptr()) };
            let surfaceless = if f.is_null() {
                std::ptr::null_mut()
            } else {
                // SAFETY: EGL_EXT_platform_base gives eglGetPlatformDisplayEXT this prototype.
                let f: unsafe extern "C" fn(c_uint, *mut c_void, *const EglInt) -> EglDisplay =
                    unsafe { std::mem::transmute(f) };
                // SAFETY: the surfaceless platform takes no native display and no attributes.
                unsafe {
                    f(
                        EGL_PLATFORM_SURFACELESS_MESA,
                        std::ptr::null_mut(),
                        std::ptr::null(),
                    )
                }
            };
            if surfaceless.is_null() {
                // SAFETY: EGL_DEFAULT_DISPLAY (null) is always a valid argument.
                unsafe { (api.get_display)(std::ptr::null_mut()) }
            } else {
                surfaceless
            }
        };
        if display.is_null() {
            return Err(fail("eglGetPlatformDisplayEXT(surfaceless)"));
        }
        let (mut major, mut minor) = (0, 0);
        // SAFETY: `display` is a display handle; the version outputs are valid for writes.
        if unsafe { (api.initialize)(display, &mut major, &mut minor) } == 0 {
            return Err(fail("eglInitialize"));
        }
        let attribs = [
            EGL_RED_SIZE,
            8,
            EGL_GREEN_SIZE,
            8,
            EGL_BLUE_SIZE,
            8,
            EGL_ALPHA_SIZE,
            8,
            EGL_DEPTH_SIZE,
            24,
            EGL_STENCIL_SIZE,
            8,
            // Without PBUFFER_BIT Mesa's surfaceless platform offers no config.
            EGL_SURFACE_TYPE,
            EGL_PBUFFER_BIT,
            EGL_RENDERABLE_TYPE,
            EGL_OPENGL_BIT,
            EGL_NONE,
        ];
        let mut config: EglConfig = std::ptr::null_mut();
        let mut n = 0;
        // SAFETY: the display is initialised; `attribs` ends with EGL_NONE; one config slot and
        // the count are valid for writes.
        let ok = unsafe { (api.choose_config)(display, attribs.as_ptr(), &mut config, 1, &mut n) };
        let terminate = || {
            // SAFETY: the display was initialised above and nothing else uses it.
            unsafe { (api.terminate)(display) };
        };
        if ok == 0 || n < 1 {
            let e = fail("eglChooseConfig (RGBA8, depth 24, pbuffer, desktop OpenGL)");
            terminate();
            return Err(e);
        }
        // SAFETY: EGL_OPENGL_API is a valid API enum.
        if unsafe { (api.bind_api)(EGL_OPENGL_API) } == 0 {
            let e = fail("eglBindAPI(OpenGL)");
            terminate();
            return Err(e);
        }
        let no_attribs = [EGL_NONE];
        // SAFETY: display and config are valid; no shared context; the attribute list is
        // terminated.
        let context = unsafe {
            (api.create_context)(display, config, std::ptr::null_mut(), no_attribs.as_ptr())
        };
        if context.is_null() {
            let e = fail("eglCreateContext");
            terminate();
            return Err(e);
        }
        // SAFETY: a surfaceless (EGL_KHR_surfaceless_context) make-current of a valid context.
        let ok = unsafe {
            (api.make_current)(display, std::ptr::null_mut(), std::ptr::null_mut(), context)
        };
        if ok == 0 {
            let e = fail("eglMakeCurrent (surfaceless)");
            // SAFETY: the context was created above and is not current.
            unsafe { (api.destroy_context)(display, context) };
            terminate();
            return Err(e);
        }
        Ok(GlContext {
            inner: Inner::Egl {
                api,
                display,
                context,
            },
            _thread_bound: PhantomData,
        })
    }

    fn osmesa(api: &'static OsMesaApi) -> Result<GlContext, MujocoError> {
        let fail = |what: &str| MujocoError::GlContext {
            backend: "OSMesa",
            message: format!("{what} failed"),
            hint: "; try --gl egl",
        };
        // SAFETY: RGBA with depth 24 and stencil 8, no accumulation buffer, no shared context.
        let context =
            unsafe { (api.create_context_ext)(OSMESA_RGBA, 24, 8, 0, std::ptr::null_mut()) };
        if context.is_null() {
            return Err(fail("OSMesaCreateContextExt"));
        }
        let side = OSMESA_SIDE as usize;
        let mut buffer = vec![0u8; 4 * side * side].into_boxed_slice();
        // SAFETY: `buffer` holds side×side RGBA bytes and lives as long as the context (it is
        // stored beside it and dropped after it is destroyed).
        let ok = unsafe {
            (api.make_current)(
                context,
                buffer.as_mut_ptr().cast(),
                GL_UNSIGNED_BYTE,
                OSMESA_SIDE,
                OSMESA_SIDE,
            )
        };
        if ok == 0 {
            // SAFETY: the context was created above.
            unsafe { (api.destroy_context)(context) };
            return Err(fail("OSMesaMakeCurrent"));
        }
        Ok(GlContext {
            inner: Inner::OsMesa {
                api,
                context,
                _buffer: buffer,
            },
            _thread_bound: PhantomData,
        })
    }
}

impl Drop for GlContext {
    fn drop(&mut self) {
        match &self.inner {
            Inner::Egl {
                api,
                display,
                context,
            } => {
                // SAFETY: display and context are ours and current on this thread (the type is
                // not Send); releasing, destroying and terminating is the documented teardown.
                unsafe {
                    (api.make_current)(
                        *display,
                        std::ptr::null_mut(),
                        std::ptr::null_mut(),
                        std::ptr::null_mut(),
                    );
                    (api.destroy_context)(*display, *context);
                    (api.terminate)(*display);
                }
            }
            Inner::OsMesa { api, context, .. } => {
                // SAFETY: the context is ours; its buffer is dropped only after this.
                unsafe { (api.destroy_context)(*context) }
            }
        }
    }
}

fn missing(backend: GlBackend, reason: String) -> MujocoError {
    MujocoError::GlMissing {
        tried: format!(
            "the {} library could not be loaded ({reason})",
            backend.name()
        ),
        packages: backend.packages(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_gl_library_is_one_line_naming_the_packages() {
        let err = load_egl("libEGL-does-not-exist.so.1")
            .err()
            .expect("cannot load");
        let e = missing(GlBackend::Egl, err);
        let text = e.to_string();
        assert!(!text.contains('\n'), "{text}");
        assert!(text.contains("libEGL-does-not-exist.so.1"), "{text}");
        assert!(
            text.contains("apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri"),
            "{text}"
        );
    }

    #[test]
    fn backend_names_parse_as_mujoco_gl_spells_them() {
        assert_eq!(GlBackend::parse("egl"), Some(GlBackend::Egl));
        assert_eq!(GlBackend::parse("OSMesa"), Some(GlBackend::OsMesa));
        assert_eq!(GlBackend::parse("glfw"), None);
    }
}
