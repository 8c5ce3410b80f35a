//! Generates the MuJoCo 2.2 bindings from Debian's `libmujoco-dev` headers with bindgen.
//!
//! The bindings are made at build time rather than committed: the headers are pinned by the
//! Debian package, bindgen runs in about a second, and a generated file can never drift from the
//! library it links against. The price is `libclang-dev` at build time (see README).

use std::env;
use std::path::{Path, PathBuf};

/// Where Debian puts the headers; `MUJOCO_INCLUDE_DIR` overrides it.
const DEFAULT_INCLUDE_DIR: &str = "/usr/include";

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-env-changed=MUJOCO_INCLUDE_DIR");
    println!("cargo:rerun-if-env-changed=MUJOCO_LIB_DIR");

    let include_dir =
        env::var("MUJOCO_INCLUDE_DIR").unwrap_or_else(|_| DEFAULT_INCLUDE_DIR.to_string());
    let header = Path::new(&include_dir).join("mujoco/mujoco.h");
    if !header.exists() {
        eprintln!(
            "error: MuJoCo headers not found at {}: install them with `apt-get install libmujoco-dev`",
            header.display()
        );
        std::process::exit(1);
    }
    println!("cargo:rerun-if-changed={}", header.display());
    if let Ok(dir) = env::var("MUJOCO_LIB_DIR") {
        println!("cargo:rustc-link-search=native={dir}");
    }
    println!("cargo:rustc-link-lib=dylib=mujoco");

    let bindings = bindgen::Builder::default()
        .header_contents("walker_mujoco.h", "#include <mujoco/mujoco.h>\n")
        .clang_arg(format!("-I{include_dir}"))
        // The allowlist is required: without it libc's math.h constants are defined twice.
        .allowlist_function("mj_.*|mju_.*|mjv_.*|mjr_.*")
        .allowlist_type("mj.*")
        .allowlist_var("mj.*|mju_user_.*|mjcb_.*")
        .default_enum_style(bindgen::EnumVariation::ModuleConsts)
        // Our error handler unwinds out of MuJoCo, so every MuJoCo function must allow unwinding.
        .override_abi(bindgen::Abi::CUnwind, "mj.*")
        .no_copy("mjData_|mjModel_|mjvScene_|mjrContext_")
        .generate_comments(false)
        .layout_tests(true)
        .parse_callbacks(Box::new(bindgen::CargoCallbacks::new()))
        .generate();
    let bindings = match bindings {
        Ok(b) => b,
        Err(e) => {
            eprintln!(
                "error: bindgen could not read the MuJoCo headers ({e}); \
                 install libclang with `apt-get install libclang-dev`"
            );
            std::process::exit(1);
        }
    };
    let out = PathBuf::from(env::var("OUT_DIR").expect("cargo sets OUT_DIR"));
    bindings
        .write_to_file(out.join("mujoco_bindings.rs"))
        .expect("write bindings to OUT_DIR");
}
