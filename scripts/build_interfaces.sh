#!/usr/bin/env bash
# Build the ROS 2 interface packages that the index has no wheel of, with the ROS 2 wheels'
# rosidl toolchain (colcon + ament_cmake; pinned in requirements.txt). Now: tf2_msgs with
# only TFMessage.msg, upstream's definition (same package, name and definition as Jazzy's
# tf2_msgs, so the same type hash: what a standard tf2 listener receives on /tf).
#
#   scripts/build_interfaces.sh             development: the ROS wheels in .venv/
#                                           (scripts/setup.sh runs this at its end)
#   scripts/build_interfaces.sh --into DIR  DIR is a venv holding the ROS wheels that plays
#                                           /opt/ros/jazzy (scripts/robot_env_test.sh): build
#                                           with its python and install into DIR itself, as
#                                           apt's ros-jazzy-tf2-msgs does
#
# Development: the package is written to .venv/ros_interfaces/src (generated from this script;
# nothing in the repo for colcon on a robot to find), built into .venv/ros_interfaces/{build,
# install}, and made importable from .venv/bin/python (console scripts and subprocesses too)
# without sourcing anything: a .pth file in the venv's site-packages adds the install's python
# directory to sys.path and its lib directory to LD_LIBRARY_PATH (where rosidl_typesupport_c
# looks for the per-typesupport libraries at run time), ahead of the ROS wheels' bootstrapper
# (ros_wheels_bootstrapper.pth), which re-executes python with that LD_LIBRARY_PATH (the .pth
# clears the bootstrapper's guard when an already bootstrapped environment lacks the lib
# directory, so that it runs again). The libraries find each other through their RUNPATH
# ($ORIGIN). A second run is skipped while the stamp (this script's content, the
# ros-jazzy-* pins, the interpreter) is current.
# The wheels' CMake export files name the build farm's Python and numpy include directories
# (/opt/python/cp311-cp311/...); they are rewritten to this interpreter's first (idempotent).
# Quiet when all is well; the build log is shown when the build fails. About 10 s on 2 cores.
set -euo pipefail

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
into=""
if [[ "${1:-}" == "--into" ]]; then
  [[ -n "${2:-}" ]] || { echo "build_interfaces.sh: --into needs a directory" >&2; exit 2; }
  into="$(cd "$2" && pwd)"
  shift 2
fi
[[ $# == 0 ]] || { echo "usage: build_interfaces.sh [--into DIR]" >&2; exit 2; }
say() { echo "build_interfaces.sh: $*" >&2; }

prefix="${into:-$repo/.venv}"          # the ROS wheels' prefix (its share/, lib/, bin/python)
py="$prefix/bin/python"
[[ -x "$py" ]] || { say "no $py (run scripts/setup.sh first)"; exit 1; }
cache="$prefix/ros_interfaces"
pyver="$("$py" -c 'import sys; print("%d.%d" % sys.version_info[:2])')"
site="$("$py" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
pth="$site/rmpc_ros_interfaces.pth"   # sorts before ros_wheels_bootstrapper.pth (it must)
pkgs=(tf2_msgs)

stamp="$cache/stamp"
want="$(cat "${BASH_SOURCE[0]}" <(grep -E '^ros-jazzy-' "$repo/requirements.txt") \
  <(echo "$prefix $("$py" -c 'import sys; print(sys.version)')") | sha256sum | cut -d' ' -f1)"
if [[ -z "$into" && -f "$stamp" && "$(cat "$stamp")" == "$want" && -f "$pth" \
  && -f "$cache/install/tf2_msgs/lib/python$pyver/site-packages/tf2_msgs/msg/_tf_message.py" ]]
then
  exit 0
fi

# --- the wheels' CMake export files: the build farm's include paths -> this interpreter's ---
"$py" - "$prefix" <<'EOF'
import glob, os, re, sys, sysconfig

import numpy

prefix = sys.argv[1]
subs = [  # numpy's first: it lies under the farm's prefix too
    (re.compile(r'/opt/python/cp3\d+-cp3\d+/lib/python3\.\d+/site-packages/numpy/_?core/include'),
     numpy.get_include()),
    (re.compile(r'/opt/python/cp3\d+-cp3\d+/include/python3\.\d+'),
     sysconfig.get_paths()['include']),
]
for path in glob.glob(os.path.join(prefix, 'share', '*', 'cmake', '*Export.cmake')):
    with open(path) as f:
        text = f.read()
    new = text
    for pattern, repl in subs:
        new = pattern.sub(repl.replace('\\', r'\\'), new)
    if new != text:
        with open(path, 'w') as f:
            f.write(new)
EOF

# --- the package sources ------------------------------------------------------------------
[[ -n "$into" ]] || rm -f "$pth"
rm -rf "$cache"
mkdir -p "$cache/src/tf2_msgs/msg"
touch "$cache/COLCON_IGNORE"   # a colcon build elsewhere never picks this up
src="$cache/src/tf2_msgs"
# upstream's file (ros2/geometry2, branch jazzy, tf2_msgs 0.36.4), verbatim
cat > "$src/msg/TFMessage.msg" <<'EOF'
geometry_msgs/TransformStamped[] transforms
EOF
cat > "$src/package.xml" <<'EOF'
<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tf2_msgs</name>
  <version>0.36.4</version>
  <description>
    tf2_msgs of ROS 2 Jazzy (geometry2), TFMessage only: built by rmpc_controller's
    scripts/build_interfaces.sh where apt's ros-jazzy-tf2-msgs is not installed.
  </description>
  <maintainer email="maintainer@example.com">rmpc_controller maintainers</maintainer>
  <license>BSD</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>

  <depend>geometry_msgs</depend>

  <exec_depend>rosidl_default_runtime</exec_depend>

  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
EOF
cat > "$src/CMakeLists.txt" <<'EOF'
cmake_minimum_required(VERSION 3.20)
project(tf2_msgs)

if(NOT CMAKE_CXX_STANDARD)
  set(CMAKE_CXX_STANDARD 17)
  set(CMAKE_CXX_STANDARD_REQUIRED ON)
endif()

find_package(ament_cmake REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(rosidl_default_generators REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TFMessage.msg"
  DEPENDENCIES geometry_msgs
)
ament_export_dependencies(rosidl_default_runtime)
ament_package()
EOF

# --- colcon build ---------------------------------------------------------------------------
# The wheels' prefix is the only underlay (its ament index lists the typesupports). RUNPATH:
# lib/*.so find each other in $ORIGIN; the Python extensions in lib/pythonX.Y/site-packages/
# tf2_msgs/ find them in $ORIGIN/../../.. (the same layout once merged into /opt/ros/jazzy).
log="$cache/build.log"
start=$SECONDS
if ! (cd "$cache" && env -u PYTHONPATH -u COLCON_PREFIX_PATH -u _ROS_WHEELS_BOOTSTRAP_COMPLETE \
    PATH="$prefix/bin:$PATH" AMENT_PREFIX_PATH="$prefix" CMAKE_PREFIX_PATH="$prefix" \
    COLCON_HOME="$cache/colcon_home" \
    "$py" -m colcon --log-base "$cache/log" build --base-paths src \
    --build-base build --install-base install \
    --event-handlers console_direct- console_cohesion+ summary- \
    --cmake-args -DBUILD_TESTING=OFF "-DPython3_EXECUTABLE=$py" \
    '-DCMAKE_INSTALL_RPATH=$ORIGIN;$ORIGIN/../../..' \
    > "$log" 2>&1); then
  cat "$log" >&2
  say "colcon build of ${pkgs[*]} failed (log: $log)"
  exit 1
fi
inst="$cache/install/tf2_msgs"
(( SECONDS - start < 60 )) || say "built ${pkgs[*]} in $((SECONDS - start)) s"

if [[ -n "$into" ]]; then
  # as apt installs it: lib/, lib/pythonX.Y/site-packages/, share/ of the ROS prefix itself
  cp -a "$inst/lib" "$inst/share" "$prefix/"
  [[ ! -d "$inst/include" ]] || cp -a "$inst/include" "$prefix/"
  rm -rf "$cache"
  check_env=(env -u _ROS_WHEELS_BOOTSTRAP_COMPLETE LD_LIBRARY_PATH="$prefix/lib")
else
  cat > "$pth" <<EOF
$inst/lib/python$pyver/site-packages
import os; d = '$inst/lib'; p = [x for x in os.environ.get('LD_LIBRARY_PATH', '').split(os.pathsep) if x]; d in p or (os.environ.update(LD_LIBRARY_PATH=os.pathsep.join([d] + p)), os.environ.pop('_ROS_WHEELS_BOOTSTRAP_COMPLETE', None))
EOF
  check_env=(env)
fi
# A publisher of the built type (rosidl_typesupport_c finds the Fast DDS typesupport library).
if ! out="$("${check_env[@]}" ROS_AUTOMATIC_DISCOVERY_RANGE=OFF "$py" -c '
import rclpy
from tf2_msgs.msg import TFMessage
ctx = rclpy.Context()
rclpy.init(context=ctx)
node = rclpy.create_node("build_interfaces_check", context=ctx)
node.create_publisher(TFMessage, "/tf", 1)
node.destroy_node()
rclpy.shutdown(context=ctx)
' 2>&1)"; then
  echo "$out" >&2
  say "the built tf2_msgs cannot be used by rclpy"
  exit 1
fi
[[ -n "$into" ]] || echo "$want" > "$stamp"
