# Sourced by the scripts: the workspace layout and a PATH on which ROS tools use Debian's
# python3 (the machine's default python3 may be a pyenv build without catkin's modules).
BLA_ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
# A dot folder: roslaunch searches a package tree for launch files following links and
# skipping only dot folders, so a visible workspace inside the package (whose src/ links back
# here) would be searched without end.
BLA_WS="${BLA_WS:-$BLA_ROOT/.ws}"
export PATH="/usr/bin:/bin:/usr/sbin:/sbin:$PATH"
export ROS_PYTHON_VERSION=3
export PYTHONNOUSERSITE=1
unset PYTHONHOME PYTHONPATH
# Build jobs: all cores, but not more than 4 (catkin with Eigen needs ~1 GB per job).
BLA_JOBS="${BLA_JOBS:-$(n=$(nproc); [ "$n" -gt 4 ] && echo 4 || echo "$n")}"

bla_source_ws() {
  # setup.bash reads unset variables; relax -u while sourcing it.
  set +u
  # shellcheck disable=SC1091
  source "$BLA_WS/devel/setup.bash"
  set -u
}

bla_loopback_env() {
  # The demo's and the soak's graph: a master on this machine, every process on the loopback.
  # Sourcing setup.bash has set ROS_HOSTNAME=localhost unless the user chose an address
  # (env-hooks/50.bla_drone_loopback.sh); roscpp's XML-RPC servers (rosout and every C++ node)
  # bind all interfaces whatever ROS_HOSTNAME says, so the preload moves them to the loopback
  # too (it does nothing where ROS_IP / ROS_HOSTNAME name a real address).
  export ROS_MASTER_URI="${ROS_MASTER_URI:-http://localhost:11311}"
  export LD_PRELOAD="libbla_loopback_only.so${LD_PRELOAD:+ $LD_PRELOAD}"
}
