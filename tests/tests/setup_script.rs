//! `scripts/setup.sh` decides by Debian package and verifies the result as the build uses it.
//! Each case runs the real script with fake `dpkg-query`, `apt-get` and `llvm-config` first on
//! PATH: the fakes answer from a package list, log what apt was asked for, and "install" a
//! package by adding it to the list (libclang-dev also drops a libclang into a fake LLVM).

use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const DPKG_QUERY: &str = r#"#!/bin/sh
# dpkg-query -W -f='${Status}' PKG
pkg=""
for a in "$@"; do pkg="$a"; done
if grep -qx "$pkg" "$FAKE/installed"; then
  printf 'install ok installed'
else
  echo "dpkg-query: no packages found matching $pkg" >&2
  exit 1
fi
"#;

const APT_GET: &str = r#"#!/bin/sh
echo "$*" >> "$FAKE/apt.log"
[ -n "${FAKE_APT_FAIL:-}" ] && exit 100
if [ "$1" = install ]; then
  for a in "$@"; do
    case "$a" in
      install|-*) ;;
      *) echo "$a" >> "$FAKE/installed"
         if [ "$a" = libclang-dev ]; then
           mkdir -p "$FAKE/llvm/lib"
           echo clang_createIndex > "$FAKE/llvm/lib/libclang-14.so"
         fi ;;
    esac
  done
fi
exit 0
"#;

/// `import rosbags` answers from a package list, `pip install` logs and "installs" it;
/// anything else goes to the real python3.
const PYTHON3: &str = r#"#!/bin/sh
if [ "$1" = -c ] && [ "$2" = "import rosbags" ]; then
  grep -qx rosbags "$FAKE/python-packages"
  exit $?
fi
if [ "$1" = -m ] && [ "$2" = pip ] && [ "$3" = install ]; then
  echo "$*" >> "$FAKE/pip.log"
  [ -n "${FAKE_PIP_FAIL:-}" ] && exit 1
  echo rosbags >> "$FAKE/python-packages"
  exit 0
fi
exec "$REAL_PYTHON3" "$@"
"#;

const LLVM_CONFIG: &str = r#"#!/bin/sh
[ "$1" = --libdir ] && echo "$FAKE/llvm/lib"
"#;

/// What the stock image has: the C++ interface library, not the C one bindgen loads.
const STOCK: &[&str] = &[
    "cmake",
    "make",
    "g++",
    "fonts-dejavu-core",
    "libclang-cpp14",
    "python3",
    "python3-pip",
];

fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("the tests crate is inside the workspace")
        .to_path_buf()
}

/// The python3 the fakes hand every other call to.
fn real_python3() -> String {
    let out = Command::new("sh")
        .args(["-c", "command -v python3"])
        .output()
        .expect("sh runs");
    String::from_utf8_lossy(&out.stdout).trim().to_string()
}

fn write_executable(path: &Path, text: &str) {
    std::fs::write(path, text).expect("write fake");
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o755)).expect("chmod fake");
}

struct Fake {
    dir: tempfile::TempDir,
}

impl Fake {
    /// Fakes with `installed` as dpkg's package list.
    fn new(installed: &[&str]) -> Fake {
        let dir = tempfile::tempdir().expect("temp dir");
        let bin = dir.path().join("bin");
        std::fs::create_dir_all(&bin).expect("bin dir");
        write_executable(&bin.join("dpkg-query"), DPKG_QUERY);
        write_executable(&bin.join("apt-get"), APT_GET);
        write_executable(&bin.join("llvm-config"), LLVM_CONFIG);
        write_executable(&bin.join("python3"), PYTHON3);
        let mut list = installed.join("\n");
        list.push('\n');
        std::fs::write(dir.path().join("installed"), list).expect("package list");
        std::fs::write(dir.path().join("python-packages"), "rosbags\n").expect("pip list");
        Fake { dir }
    }

    /// The Python packages start without rosbags.
    fn without_rosbags(self) -> Fake {
        std::fs::write(self.path().join("python-packages"), "").expect("pip list");
        self
    }

    fn pip_calls(&self) -> Vec<String> {
        std::fs::read_to_string(self.path().join("pip.log"))
            .unwrap_or_default()
            .lines()
            .map(str::to_string)
            .collect()
    }

    fn path(&self) -> &Path {
        self.dir.path()
    }

    /// PATH with the fakes first.
    fn search_path(&self) -> String {
        let rest = std::env::var("PATH").unwrap_or_default();
        format!("{}:{rest}", self.path().join("bin").display())
    }

    fn apt_calls(&self) -> Vec<String> {
        std::fs::read_to_string(self.path().join("apt.log"))
            .unwrap_or_default()
            .lines()
            .map(str::to_string)
            .collect()
    }

    /// `bash -c SCRIPT` in the repository root with the fakes on PATH.
    fn run(&self, script: &str, path: &str, extra_env: &[(&str, &str)]) -> Output {
        let mut command = Command::new("bash");
        command
            .arg("-c")
            .arg(script)
            .current_dir(repo_root())
            .env("PATH", path)
            .env("FAKE", self.path())
            .env("REAL_PYTHON3", real_python3())
            .env_remove("LIBCLANG_PATH")
            .env_remove("OSVP_LIBCLANG_DIRS")
            .env_remove("OSVP_FONT");
        for (k, v) in extra_env {
            command.env(k, v);
        }
        command.output().expect("bash runs")
    }
}

/// Fakes for a machine that has every package, with `files` (each exporting the C API) in the
/// folder `dir` of the fake's own tree; returns the fakes and that folder.
fn all_installed_with(dir: &str, files: &[&str]) -> (Fake, PathBuf) {
    let mut all = STOCK.to_vec();
    all.push("libclang-dev");
    let fake = Fake::new(&all);
    let lib_dir = fake.path().join(dir);
    std::fs::create_dir_all(&lib_dir).expect("lib dir");
    for f in files {
        std::fs::write(lib_dir.join(f), "clang_createIndex").expect("lib");
    }
    (fake, lib_dir)
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

#[test]
fn the_stock_image_gets_libclang_dev_and_bindgen_finds_it() {
    let fake = Fake::new(STOCK);
    let out = fake.run(
        "set -euo pipefail; source scripts/setup.sh; printf 'LIBCLANG_PATH=%s\\n' \"${LIBCLANG_PATH:-}\"",
        &fake.search_path(),
        &[],
    );
    let stdout = text(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", text(&out.stderr));
    let installs: Vec<String> = fake
        .apt_calls()
        .into_iter()
        .filter(|c| c.starts_with("install"))
        .collect();
    assert_eq!(installs.len(), 1, "one apt-get install: {installs:?}");
    let asked: Vec<&str> = installs[0]
        .split_whitespace()
        .filter(|a| *a != "install" && !a.starts_with('-'))
        .collect();
    assert_eq!(asked, vec!["libclang-dev"], "{installs:?}");
    // Found through llvm-config, where bindgen looks by itself: nothing to export.
    assert!(stdout.contains("LIBCLANG_PATH=\n"), "{stdout}");
    let lib_dir = fake.path().join("llvm/lib");
    let summary = stdout
        .lines()
        .find(|l| l.starts_with("setup: installed"))
        .unwrap_or_else(|| panic!("summary line in {stdout}"));
    assert!(
        summary.starts_with("setup: installed libclang-dev;"),
        "{summary}"
    );
    assert!(
        summary.contains(&format!(
            "libclang {}",
            lib_dir.join("libclang-14.so").display()
        )),
        "{summary}"
    );
}

#[test]
fn nothing_is_installed_when_every_package_is_there() {
    let (fake, _) = all_installed_with("llvm/lib", &["libclang.so.1"]);
    let out = fake.run("bash scripts/setup.sh", &fake.search_path(), &[]);
    let stdout = text(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", text(&out.stderr));
    assert!(fake.apt_calls().is_empty(), "{:?}", fake.apt_calls());
    assert!(stdout.contains("setup: installed nothing;"), "{stdout}");
}

#[test]
fn a_failed_install_stops_with_what_failed() {
    let fake = Fake::new(STOCK);
    let out = fake.run(
        "bash scripts/setup.sh",
        &fake.search_path(),
        &[("FAKE_APT_FAIL", "1")],
    );
    let stderr = text(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains("libclang-dev") && stderr.contains("failed"),
        "{stderr}"
    );
    assert!(!text(&out.stdout).contains("setup: installed"));
}

/// A libclang in a folder bindgen does not search is exported as LIBCLANG_PATH.
#[test]
fn a_libclang_elsewhere_is_exported_for_bindgen() {
    let (fake, lib_dir) = all_installed_with("opt-llvm", &["libclang-cpp.so.17", "libclang-17.so"]);
    let dirs = lib_dir.display().to_string();
    let out = fake.run(
        "set -euo pipefail; source scripts/setup.sh; printf 'LIBCLANG_PATH=%s\\n' \"${LIBCLANG_PATH:-}\"",
        &fake.search_path(),
        &[("OSVP_LIBCLANG_DIRS", dirs.as_str())],
    );
    let stdout = text(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", text(&out.stderr));
    assert!(
        stdout.contains(&format!("LIBCLANG_PATH={dirs}\n")),
        "{stdout}"
    );
    assert!(
        stdout.contains(&format!(
            "libclang {}",
            lib_dir.join("libclang-17.so").display()
        )),
        "{stdout}"
    );
}

/// The C++ interface library alone (the old glob's mistake) is not libclang.
#[test]
fn libclang_cpp_alone_is_reported_missing() {
    let (fake, lib_dir) = all_installed_with("only-cpp", &["libclang-cpp.so.14"]);
    let dirs = lib_dir.display().to_string();
    let out = fake.run(
        "bash scripts/setup.sh",
        &fake.search_path(),
        &[("OSVP_LIBCLANG_DIRS", dirs.as_str())],
    );
    let stderr = text(&out.stderr);
    assert!(!out.status.success(), "{}", text(&out.stdout));
    assert!(stderr.contains("missing: libclang"), "{stderr}");
}

/// Without apt nothing is installed; a missing need is named, and the script stops.
#[test]
fn without_apt_it_names_what_to_install_and_stops() {
    let fake = Fake::new(STOCK);
    // Every command of PATH but the package tools, linked into one folder.
    let tools = fake.path().join("tools");
    std::fs::create_dir_all(&tools).expect("tools dir");
    write_executable(&tools.join("python3"), PYTHON3);
    let real_path = std::env::var("PATH").unwrap_or_default();
    for dir in real_path.split(':') {
        let Ok(entries) = std::fs::read_dir(dir) else {
            continue;
        };
        for entry in entries.flatten() {
            let name = entry.file_name();
            let skip = ["apt-get", "apt", "dpkg", "dpkg-query", "llvm-config"];
            if skip.iter().any(|s| name == *s) || tools.join(&name).exists() {
                continue;
            }
            let _ = std::os::unix::fs::symlink(entry.path(), tools.join(&name));
        }
    }
    let empty = fake.path().join("no-libclang");
    std::fs::create_dir_all(&empty).expect("empty dir");
    let dirs = empty.display().to_string();
    let out = fake.run(
        "bash scripts/setup.sh",
        &tools.display().to_string(),
        &[("OSVP_LIBCLANG_DIRS", dirs.as_str())],
    );
    let stderr = text(&out.stderr);
    assert!(!out.status.success(), "{}", text(&out.stdout));
    assert!(stderr.contains("no apt-get"), "{stderr}");
    assert!(stderr.contains("missing: libclang"), "{stderr}");
    assert!(fake.apt_calls().is_empty());
}

/// rosbags is installed with pip, pinned, only when `import rosbags` fails; a failed install
/// is a missing need.
#[test]
fn rosbags_is_pip_installed_only_when_missing() {
    let (fake, _) = all_installed_with("llvm/lib", &["libclang.so.1"]);
    let out = fake.run("bash scripts/setup.sh", &fake.search_path(), &[]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(fake.pip_calls().is_empty(), "{:?}", fake.pip_calls());
    assert!(text(&out.stdout).contains("rosbags"), "found rosbags");

    let (fake, _) = all_installed_with("llvm/lib", &["libclang.so.1"]);
    let fake = fake.without_rosbags();
    let out = fake.run("bash scripts/setup.sh", &fake.search_path(), &[]);
    let stdout = text(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", text(&out.stderr));
    let calls = fake.pip_calls();
    assert_eq!(calls.len(), 1, "{calls:?}");
    assert!(calls[0].contains("rosbags==0.11.9"), "{calls:?}");
    assert!(stdout.contains("setup: installed rosbags;"), "{stdout}");
    assert!(fake.apt_calls().is_empty(), "{:?}", fake.apt_calls());

    let (fake, _) = all_installed_with("llvm/lib", &["libclang.so.1"]);
    let fake = fake.without_rosbags();
    let out = fake.run(
        "bash scripts/setup.sh",
        &fake.search_path(),
        &[("FAKE_PIP_FAIL", "1")],
    );
    let stderr = text(&out.stderr);
    assert!(!out.status.success(), "{}", text(&out.stdout));
    assert!(
        stderr.contains("missing: the Python package rosbags"),
        "{stderr}"
    );
    // Once plainly, once allowed past Debian's externally-managed guard.
    assert_eq!(fake.pip_calls().len(), 2, "{:?}", fake.pip_calls());
}
