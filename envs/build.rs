//! Put a copy of libmujoco inside the target directory and name it as a link-search path.
//!
//! Binaries find libmujoco through the rpath set in `.cargo/config.toml`, but rustdoc does not
//! get those flags, so doctests (here and in crates that depend on this one) would fail to
//! load it. Cargo puts link-search paths that lie inside the target directory on the loader
//! path when it runs tests and doctests; the copy in `OUT_DIR` is such a path.

use std::path::{Path, PathBuf};
use std::{env, fs};

const LIB: &str = "libmujoco.so.3.17.0";

fn main() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    let (Ok(dir), Ok(out)) = (env::var("MUJOCO_DYNAMIC_LINK_DIR"), env::var("OUT_DIR")) else {
        return;
    };
    let src = Path::new(&dir).join(LIB);
    println!("cargo::rerun-if-changed={}", src.display());
    if !src.is_file() {
        println!(
            "cargo::warning=offdyn-envs: {} not found; run scripts/setup-mujoco.sh",
            src.display()
        );
        return;
    }
    let dest_dir = PathBuf::from(out).join("mujoco-lib");
    let dest = dest_dir.join(LIB);
    let tmp = dest_dir.join(format!("{LIB}.partial"));
    let copied = fs::create_dir_all(&dest_dir)
        .and_then(|()| fs::copy(&src, &tmp))
        .and_then(|_| fs::rename(&tmp, &dest));
    match copied {
        Ok(()) => println!("cargo::rustc-link-search=native={}", dest_dir.display()),
        Err(e) => println!(
            "cargo::warning=offdyn-envs: could not copy {}: {e}",
            src.display()
        ),
    }
}
