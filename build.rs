//! Obtains MuJoCo 3.17.0 for the physics rig and points the linker and the loader at it.
//!
//! The library is `libmujoco.so.3.17.0` from the `mujoco==3.17.0` wheel on PyPI: pip downloads the
//! wheel into a cache outside the clone and the library is unpacked beside it, so every clone and
//! build reuses one copy. `DEXLOOP_MUJOCO_DIR` names a folder that already holds the library instead.
//! mujoco-rs links `-lmujoco` through `build/mujoco/libmujoco.so`, a linker script that resolves to
//! the versioned file in that folder; the binaries carry the folder as their run path.

use std::path::{Path, PathBuf};
use std::process::Command;

const VERSION: &str = "3.17.0";

fn main() {
    for var in ["DEXLOOP_MUJOCO_DIR", "XDG_CACHE_HOME", "HOME", "PYTHON"] {
        println!("cargo::rerun-if-env-changed={var}");
    }
    println!("cargo::rerun-if-changed=build.rs");
    if std::env::var("DOCS_RS").is_ok() {
        return;
    }
    let lib_name = format!("libmujoco.so.{VERSION}");
    let dir = match std::env::var_os("DEXLOOP_MUJOCO_DIR").filter(|d| !d.is_empty()) {
        // A relative folder is taken from the crate's root, where cargo runs this script.
        Some(dir) => std::env::current_dir().map(|cwd| cwd.join(dir)).unwrap_or_default(),
        None => cache_dir().join(format!("mujoco-{VERSION}")),
    };
    let lib = dir.join(&lib_name);
    if !lib.is_file() {
        if let Err(why) = fetch_wheel_library(&dir, &lib_name) {
            panic!(
                "\n\ndexloop's physics rig needs MuJoCo {VERSION} ({lib_name}), and it could not be fetched: {why}\n\
                 The build fetches it with `python3 -m pip download --no-deps mujoco=={VERSION}` into {}.\n\
                 Install python3 with pip (Debian: apt install python3-pip), or download that wheel yourself,\n\
                 unpack mujoco/{lib_name} from it and set DEXLOOP_MUJOCO_DIR to its folder.\n",
                dir.display()
            );
        }
    }
    println!("cargo::rerun-if-changed={}", lib.display());
    println!("cargo::rustc-link-search=native={}", dir.display());
    println!("cargo::rustc-link-arg=-Wl,-rpath,{}", dir.display());
    println!("cargo::rustc-env=DEXLOOP_MUJOCO_LIB={}", lib.display());
}

/// `$XDG_CACHE_HOME/dexloop`, else `~/.cache/dexloop` (an unset, empty or relative variable is
/// passed over, as the XDG spec says), else the system's temporary folder.
fn cache_dir() -> PathBuf {
    let absolute = |var: &str| std::env::var_os(var).map(PathBuf::from).filter(|p| p.is_absolute());
    let base = absolute("XDG_CACHE_HOME")
        .or_else(|| absolute("HOME").map(|h| h.join(".cache")))
        .unwrap_or_else(std::env::temp_dir);
    base.join("dexloop")
}

/// Download the wheel with pip and unpack the one library file from it (a wheel is a zip file).
fn fetch_wheel_library(dir: &Path, lib_name: &str) -> Result<(), String> {
    let wheels = dir.join("wheel");
    std::fs::create_dir_all(&wheels).map_err(|e| format!("creating {}: {e}", wheels.display()))?;
    let python = std::env::var("PYTHON").unwrap_or_else(|_| "python3".to_string());
    let spec = format!("mujoco=={VERSION}");
    let status = Command::new(&python)
        .args(["-m", "pip", "download", "--quiet", "--no-deps", "--only-binary=:all:", &spec, "-d"])
        .arg(&wheels)
        .status()
        .map_err(|e| format!("running {python}: {e}"))?;
    if !status.success() {
        return Err(format!("`{python} -m pip download {spec}` failed ({status})"));
    }
    // Unpack to a temporary name first, so an interrupted build never leaves half a library.
    let unpack = r#"
import glob, os, sys, zipfile
wheels, member, target = sys.argv[1], sys.argv[2], sys.argv[3]
found = sorted(glob.glob(os.path.join(wheels, "mujoco-*.whl")))
if not found:
    sys.exit("no mujoco wheel in " + wheels)
with zipfile.ZipFile(found[-1]) as z, open(target + ".part", "wb") as out:
    out.write(z.read(member))
os.replace(target + ".part", target)
"#;
    let target = dir.join(lib_name);
    let status = Command::new(&python)
        .args(["-c", unpack])
        .arg(&wheels)
        .arg(format!("mujoco/{lib_name}"))
        .arg(&target)
        .status()
        .map_err(|e| format!("running {python}: {e}"))?;
    if !status.success() {
        return Err(format!("unpacking mujoco/{lib_name} from the wheel failed ({status})"));
    }
    Ok(())
}
