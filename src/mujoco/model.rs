//! A compiled MuJoCo model: the read-only description that every simulation of it shares.

use std::ffi::{c_char, c_int, CStr, CString};
use std::path::{Path, PathBuf};
use std::ptr::NonNull;

use super::error::{catch, install_handlers, MujocoError};
use super::sys;

/// What a joint lets its body do.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum JointKind {
    Free,
    Ball,
    Slide,
    Hinge,
}

/// An `mjModel`, owned, freed on drop. Shared by reference between simulation threads.
pub struct Model {
    ptr: NonNull<sys::mjModel>,
}

// SAFETY: MuJoCo's programming guide ("Multi-threading") states that every top-level API function
// treats mjModel as const, so one model may be read from many threads at once, each stepping its
// own mjData. `Model` exposes no way to mutate the model after loading, so sharing it is sound.
unsafe impl Send for Model {}
// SAFETY: as above; all access through `&Model` is read-only.
unsafe impl Sync for Model {}

const ERROR_BUF: usize = 1024;

/// The file name under which an in-memory model is placed in MuJoCo's virtual file system.
const VFS_NAME: &str = "walker_model.xml";

impl Model {
    /// Loads and compiles an MJCF file.
    pub fn from_file(path: &Path) -> Result<Model, MujocoError> {
        let load_err = |message: String| MujocoError::Load {
            path: path.to_path_buf(),
            message,
        };
        if !path.is_file() {
            return Err(load_err(
                "no such file (check the path, or leave it out to use the built-in walker)".into(),
            ));
        }
        let c_path = CString::new(path.as_os_str().as_encoded_bytes())
            .map_err(|_| load_err("the path contains a NUL byte".into()))?;
        Self::load(path.to_path_buf(), &c_path, None)
    }

    /// Compiles an MJCF document held in memory; `name` is used in error messages.
    pub fn from_xml_str(xml: &str, name: &str) -> Result<Model, MujocoError> {
        let shown = PathBuf::from(name);
        let load_err = |message: String| MujocoError::Load {
            path: shown.clone(),
            message,
        };
        let len = c_int::try_from(xml.len()).map_err(|_| load_err("document too large".into()))?;
        install_handlers();
        let c_name = CString::new(VFS_NAME).expect("constant has no NUL");
        // mjVFS is about 2 MB (2000 names of 1000 bytes), so it lives on the heap.
        let mut vfs: Box<std::mem::MaybeUninit<sys::mjVFS>> = Box::new_uninit();
        let vfs_ptr = vfs.as_mut_ptr();
        // SAFETY: `vfs_ptr` points to writable, properly aligned memory for one mjVFS, which
        // mj_defaultVFS initialises without reading it.
        unsafe { sys::mj_defaultVFS(vfs_ptr) };
        // SAFETY: the VFS is initialised; the name is NUL-terminated and shorter than mjMAXVFSNAME.
        let rc = unsafe { sys::mj_makeEmptyFileVFS(vfs_ptr, c_name.as_ptr(), len) };
        if rc != 0 {
            // SAFETY: the VFS is initialised; deleting frees whatever it allocated.
            unsafe { sys::mj_deleteVFS(vfs_ptr) };
            return Err(load_err(format!(
                "MuJoCo's VFS refused the file (code {rc})"
            )));
        }
        // SAFETY: mj_makeEmptyFileVFS returned 0, so slot `nfile - 1` holds a buffer of exactly
        // `len` bytes, into which we copy the document (non-overlapping: ours is a Rust string).
        unsafe {
            let slot = ((*vfs_ptr).nfile - 1) as usize;
            let dst = (*vfs_ptr).filedata[slot] as *mut u8;
            std::ptr::copy_nonoverlapping(xml.as_ptr(), dst, xml.len());
        }
        let result = Self::load(shown, &c_name, Some(vfs_ptr));
        // SAFETY: the VFS is initialised and no longer used; this frees the file buffer.
        unsafe { sys::mj_deleteVFS(vfs_ptr) };
        result
    }

    fn load(
        shown: PathBuf,
        c_path: &CStr,
        vfs: Option<*mut sys::mjVFS>,
    ) -> Result<Model, MujocoError> {
        install_handlers();
        let mut err = vec![0 as c_char; ERROR_BUF];
        let vfs_ptr = vfs.map_or(std::ptr::null(), |p| p as *const sys::mjVFS);
        let raw = catch("mj_loadXML", || {
            // SAFETY: the path is NUL-terminated, `vfs_ptr` is null or an initialised VFS, and
            // `err` has ERROR_BUF writable bytes, the length we pass.
            unsafe {
                sys::mj_loadXML(
                    c_path.as_ptr(),
                    vfs_ptr,
                    err.as_mut_ptr(),
                    ERROR_BUF as c_int,
                )
            }
        })
        .map_err(|e| MujocoError::Load {
            path: shown.clone(),
            message: e.to_string(),
        })?;
        match NonNull::new(raw) {
            Some(ptr) => Ok(Model { ptr }),
            None => {
                // SAFETY: MuJoCo NUL-terminates the message within the buffer it was given.
                let message = unsafe { CStr::from_ptr(err.as_ptr()) }
                    .to_string_lossy()
                    .trim()
                    .replace('\n', "; ");
                Err(MujocoError::Load {
                    path: shown,
                    message: if message.is_empty() {
                        "MuJoCo gave no reason".into()
                    } else {
                        message
                    },
                })
            }
        }
    }

    pub(crate) fn raw(&self) -> &sys::mjModel {
        // SAFETY: `ptr` came from a successful mj_loadXML and stays valid until drop.
        unsafe { self.ptr.as_ref() }
    }

    pub(crate) fn as_ptr(&self) -> *const sys::mjModel {
        self.ptr.as_ptr()
    }

    /// Number of position coordinates.
    pub fn nq(&self) -> usize {
        self.raw().nq as usize
    }
    /// Number of degrees of freedom.
    pub fn nv(&self) -> usize {
        self.raw().nv as usize
    }
    /// Number of actuators.
    pub fn nu(&self) -> usize {
        self.raw().nu as usize
    }
    /// Physics timestep in seconds.
    pub fn timestep(&self) -> f64 {
        self.raw().opt.timestep
    }
    /// The reference configuration, `[nq]`.
    pub fn qpos0(&self) -> &[f64] {
        // SAFETY: qpos0 holds nq numbers for the model's lifetime.
        unsafe { std::slice::from_raw_parts(self.raw().qpos0, self.nq()) }
    }
    /// Control range of actuator `i` as `(lo, hi)`, or `None` if it is not limited.
    pub fn ctrl_range(&self, i: usize) -> Option<(f64, f64)> {
        assert!(i < self.nu(), "actuator index out of range");
        // SAFETY: both arrays hold nu (resp. 2*nu) entries and `i < nu`.
        unsafe {
            if *self.raw().actuator_ctrllimited.add(i) == 0 {
                return None;
            }
            let r = self.raw().actuator_ctrlrange.add(2 * i);
            Some((*r, *r.add(1)))
        }
    }
    /// The joints' names in model order (empty for an unnamed joint), with their `qpos` and
    /// `qvel` addresses: `(name, qpos index, dof index)`.
    pub fn joints(&self) -> Vec<(String, usize, usize)> {
        let m = self.raw();
        (0..m.njnt as usize)
            .map(|j| {
                // SAFETY: name_jntadr, jnt_qposadr and jnt_dofadr hold njnt entries and `j <
                // njnt`; `names` holds nnames bytes of NUL-terminated strings, and each
                // name_jntadr entry is an offset of one of them.
                unsafe {
                    let name =
                        std::ffi::CStr::from_ptr(m.names.add(*m.name_jntadr.add(j) as usize));
                    (
                        name.to_string_lossy().into_owned(),
                        *m.jnt_qposadr.add(j) as usize,
                        *m.jnt_dofadr.add(j) as usize,
                    )
                }
            })
            .collect()
    }
    /// Joint `j`'s kind and axis (in its body's frame; unused for free and ball joints).
    pub fn joint_kind(&self, j: usize) -> (JointKind, [f64; 3]) {
        let m = self.raw();
        assert!(j < m.njnt as usize, "joint index out of range");
        // SAFETY: jnt_type holds njnt entries and jnt_axis 3·njnt, and `j < njnt`.
        let (t, axis) = unsafe {
            let a = m.jnt_axis.add(3 * j);
            (*m.jnt_type.add(j) as u32, [*a, *a.add(1), *a.add(2)])
        };
        let kind = match t {
            sys::mjtJoint_::mjJNT_FREE => JointKind::Free,
            sys::mjtJoint_::mjJNT_BALL => JointKind::Ball,
            sys::mjtJoint_::mjJNT_SLIDE => JointKind::Slide,
            _ => JointKind::Hinge,
        };
        (kind, axis)
    }
    /// The joint actuator `i` drives, or `None` if it acts through a tendon, site or body.
    pub fn actuator_joint(&self, i: usize) -> Option<usize> {
        let m = self.raw();
        assert!(i < self.nu(), "actuator index out of range");
        // SAFETY: actuator_trntype holds nu entries and actuator_trnid 2·nu, and `i < nu`.
        unsafe {
            match *m.actuator_trntype.add(i) as u32 {
                sys::mjtTrn_::mjTRN_JOINT | sys::mjtTrn_::mjTRN_JOINTINPARENT => {
                    usize::try_from(*m.actuator_trnid.add(2 * i)).ok()
                }
                _ => None,
            }
        }
    }
    /// The first gear ratio of actuator `i` (its torque per unit control).
    pub fn actuator_gear(&self, i: usize) -> f64 {
        assert!(i < self.nu(), "actuator index out of range");
        // SAFETY: actuator_gear holds 6·nu entries and `i < nu`.
        unsafe { *self.raw().actuator_gear.add(6 * i) }
    }
    /// The id of the geom named `name`, or `None` if the model has none of that name.
    pub fn geom_id(&self, name: &str) -> Option<usize> {
        let c = CString::new(name).ok()?;
        // SAFETY: the model is valid and `c` is NUL-terminated; mj_name2id only reads both and
        // returns -1 for an unknown name.
        let id = unsafe {
            sys::mj_name2id(self.as_ptr(), sys::mjtObj_::mjOBJ_GEOM as c_int, c.as_ptr())
        };
        usize::try_from(id).ok()
    }
    /// Number of geoms.
    pub fn ngeom(&self) -> usize {
        self.raw().ngeom as usize
    }
    /// The body geom `g` belongs to (0 is the world body: the floor and other fixed scenery).
    pub fn geom_body(&self, g: usize) -> usize {
        assert!(g < self.ngeom(), "geom index out of range");
        // SAFETY: geom_bodyid holds ngeom entries and `g < ngeom`.
        unsafe { *self.raw().geom_bodyid.add(g) as usize }
    }
    /// Bytes one simulation (`mjData`) of this model allocates: its stack and buffer.
    pub fn data_bytes(&self) -> u64 {
        let m = self.raw();
        (m.nstack.max(0) as u64) * std::mem::size_of::<sys::mjtNum>() as u64
            + m.nbuffer.max(0) as u64
    }
    /// The integrator's name, as in the MJCF `integrator` attribute.
    pub fn integrator(&self) -> &'static str {
        match self.raw().opt.integrator as u32 {
            sys::mjtIntegrator_::mjINT_EULER => "Euler",
            sys::mjtIntegrator_::mjINT_RK4 => "RK4",
            sys::mjtIntegrator_::mjINT_IMPLICIT => "implicit",
            _ => "unknown",
        }
    }
}

impl Drop for Model {
    fn drop(&mut self) {
        // SAFETY: the pointer is valid and owned; every Data borrowing it is gone (lifetimes).
        unsafe { sys::mj_deleteModel(self.ptr.as_ptr()) }
    }
}

impl std::fmt::Debug for Model {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Model")
            .field("nq", &self.nq())
            .field("nv", &self.nv())
            .field("nu", &self.nu())
            .field("timestep", &self.timestep())
            .finish()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn missing_and_malformed_models_return_mujoco_messages() {
        let missing =
            Model::from_file(std::path::Path::new("/nonexistent/walker.xml")).unwrap_err();
        assert!(
            missing.to_string().contains("/nonexistent/walker.xml"),
            "{missing}"
        );
        let bad = Model::from_xml_str("<mujoco><worldbody><body>", "broken.xml").unwrap_err();
        let text = bad.to_string();
        assert!(
            text.contains("broken.xml") && text.contains("XML"),
            "{text}"
        );
        let unknown = Model::from_xml_str(
            "<mujoco><actuator><motor joint=\"nope\"/></actuator></mujoco>",
            "unknown-joint.xml",
        )
        .unwrap_err();
        assert!(unknown.to_string().contains("nope"), "{unknown}");
        assert!(!std::path::Path::new("MUJOCO_LOG.TXT").exists());
    }
}
