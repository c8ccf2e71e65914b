#!/usr/bin/env bash
# Installs and checks what the build and the tests need, deciding by Debian package and then
# verifying each need the way the build uses it:
#   cmake, make, g++      HiGHS (highs-sys) builds from source with cmake and a C++ compiler
#   libclang-dev          highs-sys runs bindgen, which loads libclang (the C library; the
#                         stock image's libclang-cpp14 is the C++ interface and does not do)
#   fonts-dejavu-core     the evaluation's plots label their axes with DejaVu Sans
#   python3 + pip         scripts/fetch_assets.sh downloads the assets with pip
#   rosbags (pip)         the ROS 2 driver's CDR test compares its bytes with this independent
#                         serialiser (robot_agent/tests/cdr_rosbags.rs); installed with pip at
#                         a pinned version only when `import rosbags` fails
# Missing packages are installed with one `apt-get install`. Where there is no apt, nothing is
# installed: if a check fails it says what to install and stops.
#
# Sourced by scripts/demo.sh and scripts/test.sh, so that a LIBCLANG_PATH it sets reaches cargo;
# it can also be run on its own (`bash scripts/setup.sh`). It ends with one line that says what it
# installed and found. Environment:
#   OSVP_LIBCLANG_DIRS  folders to search for libclang instead of the defaults (space-separated);
#                       the one it is found in is exported as LIBCLANG_PATH
#   OSVP_FONT           the TrueType font for the plots, instead of DejaVu Sans' usual path
#   LIBCLANG_PATH       honoured first if set, as bindgen does

osvp_setup_packages=(cmake make g++ libclang-dev fonts-dejavu-core)
osvp_rosbags_version=0.11.9

osvp_pkg_installed() {
  [ "$(dpkg-query -W -f='${Status}' "$1" 2>/dev/null)" = "install ok installed" ]
}

# The folder holding the libclang C library that bindgen (clang-sys) would load: the same file
# names it accepts (libclang.so, libclang.so.N, libclang-N.so, libclang-N.so.M; never
# libclang-cpp), and the C API inside.
osvp_find_libclang() {
  local dirs=()
  if [ -n "${OSVP_LIBCLANG_DIRS:-}" ]; then
    read -r -a dirs <<<"$OSVP_LIBCLANG_DIRS"
  else
    [ -n "${LIBCLANG_PATH:-}" ] && dirs+=("$LIBCLANG_PATH")
    if command -v llvm-config >/dev/null 2>&1; then
      dirs+=("$(llvm-config --libdir 2>/dev/null)")
    fi
    local d
    for d in /usr/lib/llvm-*/lib /usr/lib/*-linux-gnu /usr/lib64 /usr/lib /usr/local/lib; do
      [ -d "$d" ] && dirs+=("$d")
    done
  fi
  local dir f name
  for dir in "${dirs[@]}"; do
    [ -d "$dir" ] || continue
    for f in "$dir"/libclang*.so*; do
      [ -f "$f" ] || continue
      name="${f##*/}"
      [[ "$name" =~ ^libclang(-[0-9][0-9.]*)?\.so(\.[0-9.]+)?$ ]] || continue
      grep -aq clang_createIndex "$f" 2>/dev/null || continue
      printf '%s\n' "$f"
      return 0
    done
  done
  return 1
}

osvp_font_path() {
  local f
  for f in ${OSVP_FONT:+"$OSVP_FONT"} /usr/share/fonts/truetype/dejavu/DejaVuSans.ttf \
    /usr/share/fonts/dejavu/DejaVuSans.ttf /usr/share/fonts/TTF/DejaVuSans.ttf; do
    [ -f "$f" ] && { printf '%s\n' "$f"; return 0; }
  done
  return 1
}

# The first line a command prints (no pipe: a pipe into head can fail the command with SIGPIPE).
osvp_first_line() {
  local out
  out="$("$@" 2>/dev/null)" || return 1
  printf '%s\n' "${out%%$'\n'*}"
}

osvp_setup() {
  local need=() installed="nothing" apt=0 pkg
  if command -v dpkg-query >/dev/null 2>&1 && command -v apt-get >/dev/null 2>&1; then
    apt=1
    for pkg in "${osvp_setup_packages[@]}"; do
      osvp_pkg_installed "$pkg" || need+=("$pkg")
    done
    # The Python may come from elsewhere (pyenv, a venv): what counts is that pip runs.
    if ! python3 -m pip --version >/dev/null 2>&1; then
      osvp_pkg_installed python3 || need+=(python3)
      osvp_pkg_installed python3-pip || need+=(python3-pip)
    fi
  fi
  if [ ${#need[@]} -gt 0 ]; then
    local sudo_cmd=()
    if [ "$(id -u)" -ne 0 ]; then
      if command -v sudo >/dev/null 2>&1; then
        sudo_cmd=(sudo)
      else
        echo "setup: missing packages ${need[*]}; run as root: apt-get install ${need[*]}" >&2
        return 1
      fi
    fi
    echo "setup: installing ${need[*]} (apt-get)"
    if ! "${sudo_cmd[@]}" apt-get update -qq ||
      ! DEBIAN_FRONTEND=noninteractive "${sudo_cmd[@]}" apt-get install -y -qq \
        --no-install-recommends "${need[@]}"; then
      echo "setup: apt-get install ${need[*]} failed" >&2
      return 1
    fi
    installed="${need[*]}"
  fi

  # Verify, as the build will use each one.
  local missing=() found=() v libclang font
  if v="$(osvp_first_line cmake --version)" && [ -n "$v" ]; then found+=("cmake ${v#cmake version }"); else missing+=("cmake"); fi
  command -v make >/dev/null 2>&1 || missing+=("make")
  if v="$(osvp_first_line g++ -dumpfullversion)" && [ -n "$v" ]; then found+=("g++ $v"); else missing+=("a C++ compiler (g++)"); fi
  if libclang="$(osvp_find_libclang)"; then
    # bindgen searches LIBCLANG_PATH, llvm-config's libdir and the default folders itself;
    # only a folder of OSVP_LIBCLANG_DIRS needs telling. (Setting it when it is not needed would
    # make builds from the scripts and from plain cargo re-run HiGHS' build in turn.)
    [ -n "${OSVP_LIBCLANG_DIRS:-}" ] && export LIBCLANG_PATH="${libclang%/*}"
    found+=("libclang $libclang")
  else
    missing+=("libclang, the C library (Debian/Ubuntu: libclang-dev; Fedora: clang-devel; or set LIBCLANG_PATH to the folder holding libclang.so)")
  fi
  if font="$(osvp_font_path)"; then found+=("font $font"); else missing+=("DejaVu Sans (fonts-dejavu-core, or set OSVP_FONT to a .ttf)"); fi
  if v="$(osvp_first_line python3 -m pip --version)" && [ -n "$v" ]; then
    found+=("python3 $(osvp_first_line python3 -c 'import platform; print(platform.python_version())') with pip")
    if ! python3 -c 'import rosbags' >/dev/null 2>&1; then
      echo "setup: installing rosbags==$osvp_rosbags_version (pip)"
      # A Debian python3 refuses system-wide pip installs unless told it may.
      if python3 -m pip install --quiet "rosbags==$osvp_rosbags_version" >/dev/null 2>&1 ||
        python3 -m pip install --quiet --break-system-packages "rosbags==$osvp_rosbags_version"; then
        if [ "$installed" = nothing ]; then installed="rosbags"; else installed="$installed rosbags"; fi
      fi
    fi
    if python3 -c 'import rosbags' >/dev/null 2>&1; then
      found+=("rosbags")
    else
      missing+=("the Python package rosbags (python3 -m pip install rosbags==$osvp_rosbags_version)")
    fi
  else
    missing+=("python3 with pip (python3 python3-pip)")
  fi
  if v="$(osvp_first_line cargo --version)" && [ -n "$v" ]; then
    found+=("$v")
  else
    missing+=("Rust 1.85 or newer (cargo, rustc; https://rustup.rs)")
  fi
  if [ ${#missing[@]} -gt 0 ]; then
    [ "$apt" -eq 0 ] && echo "setup: no apt-get/dpkg-query here, so nothing was installed" >&2
    printf 'setup: missing: %s\n' "${missing[@]}" >&2
    echo "setup: install these, then run the command again" >&2
    return 1
  fi
  local summary
  summary="$(printf '%s, ' "${found[@]}")"
  echo "setup: installed ${installed}; found ${summary%, }"
}

if [ "${BASH_SOURCE[0]}" = "$0" ]; then
  osvp_setup
  exit $?
fi
osvp_setup
