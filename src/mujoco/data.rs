//! One simulation's state (`mjData`), tied by lifetime to the model it simulates.

use std::ptr::NonNull;

use super::error::{catch, MujocoError};
use super::model::Model;
use super::sys;

/// Counts of the warnings MuJoCo raises when a simulation goes numerically bad.
///
/// MuJoCo 2.2 answers a bad `qpos`, `qvel` or `qacc` inside `mj_step` by silently resetting the
/// simulation to `qpos0` and counting the warning; these counters are how walker notices.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Instability {
    pub bad_qpos: u32,
    pub bad_qvel: u32,
    pub bad_qacc: u32,
    pub bad_ctrl: u32,
}

impl Instability {
    /// Whether MuJoCo reset the state behind our back.
    pub fn diverged(&self) -> bool {
        self.bad_qpos + self.bad_qvel + self.bad_qacc > 0
    }
}

/// One contact MuJoCo found in the last `mj_forward` or `mj_step`: the two geoms it pairs and
/// the normal force between them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Contact {
    pub geom1: usize,
    pub geom2: usize,
    /// Signed distance between the geoms (negative: they overlap), metres.
    pub dist: f64,
    /// The normal component of the contact force, newtons (≥ 0 for a pushing contact; 0 for a
    /// contact excluded from the constraint solver).
    pub normal_force: f64,
}

impl Contact {
    /// Whether the contact pairs geom `a` with geom `b`, in either order.
    pub fn pairs(&self, a: usize, b: usize) -> bool {
        (self.geom1 == a && self.geom2 == b) || (self.geom1 == b && self.geom2 == a)
    }
    /// The geom paired with `g`, if `g` is one of the two.
    pub fn other(&self, g: usize) -> Option<usize> {
        if self.geom1 == g {
            Some(self.geom2)
        } else if self.geom2 == g {
            Some(self.geom1)
        } else {
            None
        }
    }
}

/// Everything [`Data::restore`] needs to continue a simulation bit for bit.
#[derive(Clone, Debug, PartialEq)]
pub struct SimState {
    pub time: f64,
    pub qpos: Vec<f64>,
    pub qvel: Vec<f64>,
    pub ctrl: Vec<f64>,
    pub qacc_warmstart: Vec<f64>,
}

/// An `mjData` for one simulation of `model`. It cannot outlive the model:
///
/// ```compile_fail
/// let data = {
///     let model = walker::mujoco::Model::from_xml_str("<mujoco/>", "x").unwrap();
///     walker::mujoco::Data::new(&model).unwrap()
/// };
/// ```
pub struct Data<'m> {
    ptr: NonNull<sys::mjData>,
    model: &'m Model,
}

// SAFETY: an mjData is plain memory owned by this value; MuJoCo keeps no thread affinity for it,
// and moving it to another thread while the shared model stays read-only is the threading scheme
// MuJoCo documents. `Data` is not `Sync`: `&Data` exposes only reads, but stepping needs `&mut`.
unsafe impl Send for Data<'_> {}

impl<'m> Data<'m> {
    /// Allocates a simulation of `model` in its reference state.
    pub fn new(model: &'m Model) -> Result<Data<'m>, MujocoError> {
        // SAFETY: the model pointer is valid for 'm; mj_makeData only reads it.
        let raw = catch("mj_makeData", || unsafe {
            sys::mj_makeData(model.as_ptr())
        })?;
        let ptr = NonNull::new(raw).ok_or(MujocoError::Engine {
            call: "mj_makeData",
            message: "out of memory".into(),
        })?;
        Ok(Data { ptr, model })
    }

    /// The model this simulation belongs to.
    pub fn model(&self) -> &'m Model {
        self.model
    }

    /// For the renderer, which reads the state through MuJoCo calls that take `mjData*`.
    pub(crate) fn as_mut_ptr(&mut self) -> *mut sys::mjData {
        self.ptr.as_ptr()
    }

    fn raw(&self) -> &sys::mjData {
        // SAFETY: `ptr` is valid and exclusively owned for the life of `self`.
        unsafe { self.ptr.as_ref() }
    }

    /// Resets to `qpos0`, zero velocity, time 0 and cleared warning counters.
    pub fn reset(&mut self) {
        // SAFETY: model and data are valid and belong together; mj_resetData raises no errors.
        unsafe { sys::mj_resetData(self.model.as_ptr(), self.ptr.as_ptr()) }
    }

    /// Advances `n` physics steps. If MuJoCo raises an error the simulation is reset and the
    /// error returned.
    pub fn step(&mut self, n: usize) -> Result<(), MujocoError> {
        let (m, d) = (self.model.as_ptr(), self.ptr.as_ptr());
        let result = catch("mj_step", || {
            for _ in 0..n {
                // SAFETY: model and data are valid, belong together, and `&mut self` makes this
                // the only access to the data.
                unsafe { sys::mj_step(m, d) }
            }
        });
        if result.is_err() {
            // An interrupted call leaves MuJoCo's stack pointer unbalanced.
            self.reset();
        }
        result
    }

    /// Computes derived quantities for the current state without advancing time.
    pub fn forward(&mut self) -> Result<(), MujocoError> {
        let (m, d) = (self.model.as_ptr(), self.ptr.as_ptr());
        // SAFETY: as in `step`.
        let result = catch("mj_forward", || unsafe { sys::mj_forward(m, d) });
        if result.is_err() {
            self.reset();
        }
        result
    }

    /// Simulation time in seconds.
    pub fn time(&self) -> f64 {
        self.raw().time
    }
    /// Positions, `[nq]`.
    pub fn qpos(&self) -> &[f64] {
        // SAFETY: qpos points to nq numbers inside the data's buffer, valid while `self` lives.
        unsafe { std::slice::from_raw_parts(self.raw().qpos, self.model.nq()) }
    }
    /// Velocities, `[nv]`.
    pub fn qvel(&self) -> &[f64] {
        // SAFETY: qvel points to nv numbers inside the data's buffer.
        unsafe { std::slice::from_raw_parts(self.raw().qvel, self.model.nv()) }
    }
    /// Controls, `[nu]`.
    pub fn ctrl(&self) -> &[f64] {
        // SAFETY: ctrl points to nu numbers inside the data's buffer.
        unsafe { std::slice::from_raw_parts(self.raw().ctrl, self.model.nu()) }
    }
    /// Mutable positions, `[nq]`.
    pub fn qpos_mut(&mut self) -> &mut [f64] {
        // SAFETY: as `qpos`; `&mut self` gives exclusive access.
        unsafe { std::slice::from_raw_parts_mut(self.raw().qpos, self.model.nq()) }
    }
    /// Mutable velocities, `[nv]`.
    pub fn qvel_mut(&mut self) -> &mut [f64] {
        // SAFETY: as `qvel`; `&mut self` gives exclusive access.
        unsafe { std::slice::from_raw_parts_mut(self.raw().qvel, self.model.nv()) }
    }
    /// Mutable controls, `[nu]`.
    pub fn ctrl_mut(&mut self) -> &mut [f64] {
        // SAFETY: as `ctrl`; `&mut self` gives exclusive access.
        unsafe { std::slice::from_raw_parts_mut(self.raw().ctrl, self.model.nu()) }
    }

    /// The state that determines the next step: time, positions, velocities, controls and the
    /// constraint solver's warm start (needed for bit-exact continuation).
    pub fn snapshot(&self) -> SimState {
        let d = self.raw();
        // SAFETY: qacc_warmstart points to nv numbers inside the data's buffer.
        let warm = unsafe { std::slice::from_raw_parts(d.qacc_warmstart, self.model.nv()) };
        SimState {
            time: d.time,
            qpos: self.qpos().to_vec(),
            qvel: self.qvel().to_vec(),
            ctrl: self.ctrl().to_vec(),
            qacc_warmstart: warm.to_vec(),
        }
    }

    /// Restores a [`Data::snapshot`] taken from a simulation of the same model.
    pub fn restore(&mut self, s: &SimState) -> Result<(), MujocoError> {
        let (nq, nv, nu) = (self.model.nq(), self.model.nv(), self.model.nu());
        if s.qpos.len() != nq
            || s.qvel.len() != nv
            || s.ctrl.len() != nu
            || s.qacc_warmstart.len() != nv
        {
            return Err(MujocoError::StateShape(format!(
                "it has sizes qpos {} qvel {} ctrl {} warmstart {}, the model needs {nq}, {nv}, \
                 {nu}, {nv}",
                s.qpos.len(),
                s.qvel.len(),
                s.ctrl.len(),
                s.qacc_warmstart.len()
            )));
        }
        self.reset();
        self.qpos_mut().copy_from_slice(&s.qpos);
        self.qvel_mut().copy_from_slice(&s.qvel);
        self.ctrl_mut().copy_from_slice(&s.ctrl);
        // SAFETY: qacc_warmstart points to nv writable numbers; `&mut self` gives exclusive access.
        let warm = unsafe { std::slice::from_raw_parts_mut(self.raw().qacc_warmstart, nv) };
        warm.copy_from_slice(&s.qacc_warmstart);
        // SAFETY: exclusive access through `&mut self`; time is a plain field.
        unsafe { (*self.ptr.as_ptr()).time = s.time };
        Ok(())
    }

    /// The contacts of the state the last `mj_forward` computed (after [`Data::step`], those
    /// of its last internal evaluation; call [`Data::forward`] for the current state's).
    pub fn contacts(&self) -> Vec<Contact> {
        let d = self.raw();
        let n = d.ncon.max(0) as usize;
        (0..n)
            .map(|i| {
                // SAFETY: `contact` holds `ncon` entries (at most nconmax) and `i < ncon`.
                let c = unsafe { &*d.contact.add(i) };
                let mut f = [0.0; 6];
                if c.efc_address >= 0 {
                    // SAFETY: model and data belong together, `i < ncon` is a valid contact id
                    // whose constraint rows exist (efc_address ≥ 0), and `f` has the 6 numbers
                    // mj_contactForce writes; it only reads the model and data.
                    unsafe {
                        sys::mj_contactForce(
                            self.model.as_ptr(),
                            self.ptr.as_ptr(),
                            i as std::ffi::c_int,
                            f.as_mut_ptr(),
                        )
                    };
                }
                Contact {
                    geom1: c.geom1.max(0) as usize,
                    geom2: c.geom2.max(0) as usize,
                    dist: c.dist,
                    normal_force: f[0],
                }
            })
            .collect()
    }

    /// The instability warnings counted since the last reset.
    pub fn instability(&self) -> Instability {
        use sys::mjtWarning_ as w;
        let warn = &self.raw().warning;
        let n = |i: u32| warn[i as usize].number.max(0) as u32;
        Instability {
            bad_qpos: n(w::mjWARN_BADQPOS),
            bad_qvel: n(w::mjWARN_BADQVEL),
            bad_qacc: n(w::mjWARN_BADQACC),
            bad_ctrl: n(w::mjWARN_BADCTRL),
        }
    }

    /// Bytes this simulation holds: the mjData struct, its buffer and its stack.
    pub fn memory_bytes(&self) -> usize {
        let d = self.raw();
        std::mem::size_of::<sys::mjData>()
            + d.nbuffer as usize
            + d.nstack as usize * std::mem::size_of::<f64>()
    }
}

impl Drop for Data<'_> {
    fn drop(&mut self) {
        // SAFETY: the pointer is valid and owned by this value.
        unsafe { sys::mj_deleteData(self.ptr.as_ptr()) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::BUILTIN_MODEL_XML;
    use crate::test_util::builtin_model;

    #[test]
    fn mujoco_error_becomes_a_rust_error_not_an_exit() {
        // A stack far too small for one step makes mj_step call mju_error ("Stack overflow"),
        // whose default handler waits for Enter and calls exit(1).
        let xml = BUILTIN_MODEL_XML.replace(
            "<size njmax=\"100\" nconmax=\"25\"/>",
            "<size njmax=\"100\" nconmax=\"25\" nstack=\"600\"/>",
        );
        let m = Model::from_xml_str(&xml, "tiny-stack.xml").unwrap();
        let mut d = Data::new(&m).unwrap();
        d.qpos_mut()[1] = 0.3;
        let err = d.step(1).unwrap_err();
        assert!(err.to_string().contains("mj_step"), "{err}");
        // The simulation was reset, and the process and MuJoCo both carry on.
        assert_eq!(d.qpos()[1], m.qpos0()[1]);
        assert_eq!(d.time(), 0.0);
        let ok = builtin_model();
        let mut d2 = Data::new(&ok).unwrap();
        d2.step(3).unwrap();
        assert!(!std::path::Path::new("MUJOCO_LOG.TXT").exists());
    }

    /// A walker lifted clear of the floor has no contact; one lowered until only its feet sink
    /// 1 cm into the floor has foot–floor contacts, each pushing (positive normal force).
    #[test]
    fn contacts_pair_geoms_and_carry_their_normal_force() {
        let m = builtin_model();
        let mut d = Data::new(&m).unwrap();
        d.qpos_mut()[1] += 1.0;
        d.forward().unwrap();
        assert!(d.contacts().is_empty(), "{:?}", d.contacts());
        // The feet's bottoms are 4 cm above the floor at qpos0, the shins' 6 cm.
        d.reset();
        d.qpos_mut()[1] -= 0.05;
        d.forward().unwrap();
        let floor = m.geom_id("floor").unwrap();
        let feet = [
            m.geom_id("foot_geom").unwrap(),
            m.geom_id("foot_left_geom").unwrap(),
        ];
        assert_eq!(m.geom_body(floor), 0);
        let cs = d.contacts();
        for f in feet {
            assert!(cs.iter().any(|c| c.pairs(f, floor)), "{cs:?}");
        }
        for c in &cs {
            assert!(feet.contains(&c.other(floor).unwrap()), "{c:?}");
            assert!(c.dist < 0.0 && c.dist > -0.011, "{c:?}");
            assert!(c.normal_force > 0.0, "{c:?}");
        }
        assert_eq!(m.geom_id("no_such_geom"), None);
        assert_eq!(m.geom_id("bad\0name"), None);
    }

    #[test]
    fn memory_per_env_is_under_one_megabyte() {
        let m = builtin_model();
        let d = Data::new(&m).unwrap();
        assert!(d.memory_bytes() < 1 << 20, "{} bytes", d.memory_bytes());
    }

    /// A state of other sizes is refused before MuJoCo sees it, and names the sizes.
    #[test]
    fn restoring_a_state_of_other_sizes_is_refused() {
        let m = builtin_model();
        let mut d = Data::new(&m).unwrap();
        let mut s = d.snapshot();
        s.qvel.pop();
        let e = d.restore(&s).unwrap_err().to_string();
        assert!(
            e.contains("does not fit the model") && e.contains("qvel 8"),
            "{e}"
        );
    }
}
