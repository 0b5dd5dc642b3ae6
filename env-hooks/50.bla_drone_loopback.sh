# bla_drone: keep a ROS graph on this machine off the network unless the user chose otherwise.
# When neither ROS_IP nor ROS_HOSTNAME is set and the master is local (ROS_MASTER_URI unset or
# on localhost / 127.x), ROS_HOSTNAME becomes localhost: rosmaster, rospy and roscpp's TCPROS
# servers then listen on 127.0.0.1 only, and the launch files preload libbla_loopback_only.so
# for roscpp's XML-RPC servers. Opt in to the network by setting ROS_IP or ROS_HOSTNAME to a
# real address before sourcing setup.bash, or BLA_EXPOSE_ROS=1 (README: "Exposing ROS").
if [ -z "${ROS_IP:-}" ] && [ -z "${ROS_HOSTNAME:-}" ] && [ "${BLA_EXPOSE_ROS:-0}" != "1" ]; then
  case "${ROS_MASTER_URI:-http://localhost:11311}" in
    http://localhost:*|http://localhost/*|http://localhost|http://127.*) export ROS_HOSTNAME=localhost ;;
  esac
fi
