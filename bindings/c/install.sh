#!/usr/bin/env bash
# Installs the voxkin C library into a prefix, like any C library:
#   PREFIX/lib/libvoxkin.so.X.Y.Z (SONAME libvoxkin.so.X) with the
#   libvoxkin.so.X and libvoxkin.so links, PREFIX/lib/libvoxkin.a,
#   PREFIX/include/voxkin.h and voxkin.hpp (the C++ layer),
#   PREFIX/lib/pkgconfig/voxkin.pc and
#   PREFIX/lib/cmake/voxkin/voxkin{Config,ConfigVersion}.cmake (imported
#   target voxkin::voxkin, the shared library; voxkin::voxkin_static too).
# The library is built without the command-line tool's dependencies.
#
# Usage: bindings/c/install.sh [PREFIX]     (default /usr/local)
set -euo pipefail
cd "$(dirname "$0")/../.."
prefix="${1:-/usr/local}"
mkdir -p "$prefix"
prefix="$(cd "$prefix" && pwd)"
version="$(sed -n 's/^version = "\(.*\)"/\1/p' Cargo.toml | head -n1)"
major="${version%%.*}"
target="${CARGO_TARGET_DIR:-$PWD/target}"
echo "building the library (release, no CLI dependencies) ..."
CARGO_TARGET_DIR="$target" cargo build --release --lib --no-default-features --quiet
lib="$target/release"
libdir="$prefix/lib"
install -d "$libdir/pkgconfig" "$libdir/cmake/voxkin" "$prefix/include"
install -m 0755 "$lib/libvoxkin.so" "$libdir/libvoxkin.so.$version"
ln -sf "libvoxkin.so.$version" "$libdir/libvoxkin.so.$major"
ln -sf "libvoxkin.so.$major" "$libdir/libvoxkin.so"
install -m 0644 "$lib/libvoxkin.a" "$libdir/libvoxkin.a"
install -m 0644 include/voxkin.h "$prefix/include/voxkin.h"
install -m 0644 include/voxkin.hpp "$prefix/include/voxkin.hpp"
cat > "$libdir/pkgconfig/voxkin.pc" <<PC
prefix=$prefix
libdir=\${prefix}/lib
includedir=\${prefix}/include

Name: voxkin
Description: Model-free markerless motion capture from volume sequences (C ABI)
Version: $version
Libs: -L\${libdir} -lvoxkin
Libs.private: -lm -lpthread -ldl
Cflags: -I\${includedir}
PC
cat > "$libdir/cmake/voxkin/voxkinConfig.cmake" <<'CMAKE'
# voxkin: imported targets voxkin::voxkin (shared) and voxkin::voxkin_static.
get_filename_component(_voxkin_prefix "${CMAKE_CURRENT_LIST_DIR}/../../.." ABSOLUTE)
if(NOT TARGET voxkin::voxkin)
  add_library(voxkin::voxkin SHARED IMPORTED)
  set_target_properties(voxkin::voxkin PROPERTIES
    IMPORTED_LOCATION "${_voxkin_prefix}/lib/libvoxkin.so"
    IMPORTED_SONAME "libvoxkin.so.@MAJOR@"
    INTERFACE_INCLUDE_DIRECTORIES "${_voxkin_prefix}/include")
  add_library(voxkin::voxkin_static STATIC IMPORTED)
  set_target_properties(voxkin::voxkin_static PROPERTIES
    IMPORTED_LOCATION "${_voxkin_prefix}/lib/libvoxkin.a"
    INTERFACE_INCLUDE_DIRECTORIES "${_voxkin_prefix}/include"
    INTERFACE_LINK_LIBRARIES "m;pthread;dl")
endif()
unset(_voxkin_prefix)
CMAKE
sed -i "s/@MAJOR@/$major/" "$libdir/cmake/voxkin/voxkinConfig.cmake"
cat > "$libdir/cmake/voxkin/voxkinConfigVersion.cmake" <<CMAKE
set(PACKAGE_VERSION "$version")
if(PACKAGE_FIND_VERSION_MAJOR STREQUAL "$major" AND NOT PACKAGE_VERSION VERSION_LESS PACKAGE_FIND_VERSION)
  set(PACKAGE_VERSION_COMPATIBLE TRUE)
  if(PACKAGE_FIND_VERSION STREQUAL PACKAGE_VERSION)
    set(PACKAGE_VERSION_EXACT TRUE)
  endif()
elseif(NOT PACKAGE_FIND_VERSION)
  set(PACKAGE_VERSION_COMPATIBLE TRUE)
endif()
CMAKE
echo "installed voxkin $version into $prefix (lib, include, lib/pkgconfig, lib/cmake/voxkin)"
