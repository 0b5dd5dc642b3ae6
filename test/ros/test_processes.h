// Helpers for the rostest clients that start nodes themselves (to stop them, kill them, or
// start them on files the test has just written): spawn, stop with a signal, wait for a
// condition, and ask the master who subscribes to a topic.
#pragma once

#include <XmlRpcValue.h>
#include <ros/master.h>
#include <ros/ros.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdio>
#include <filesystem>
#include <functional>
#include <string>

namespace bla_test {

// The folder of the node executables (eeg_replay's, given by CMake).
inline std::string node_dir() { return std::filesystem::path(BLA_EEG_REPLAY).parent_path().string(); }

inline bool wait_for(const std::function<bool()>& done, double seconds) {
  const ros::WallTime end = ros::WallTime::now() + ros::WallDuration(seconds);
  while (ros::ok() && ros::WallTime::now() < end) {
    if (done()) return true;
    ros::WallDuration(0.02).sleep();
  }
  return done();
}

// Runs `cmd` through /bin/sh (exec'd, so the pid is the command's).
inline pid_t spawn(const std::string& cmd) {
  std::printf("starting: %s\n", cmd.c_str());
  std::fflush(stdout);
  const pid_t pid = ::fork();
  if (pid == 0) {
    ::execl("/bin/sh", "sh", "-c", ("exec " + cmd).c_str(), static_cast<char*>(nullptr));
    ::_exit(127);
  }
  return pid;
}

// Sends `sig` (0: none) and waits up to `seconds`; returns the wait status, or -1 when the
// process had to be killed.
inline int finish(pid_t pid, int sig, double seconds) {
  if (sig) ::kill(pid, sig);
  const ros::WallTime end = ros::WallTime::now() + ros::WallDuration(seconds);
  int status = 0;
  while (ros::WallTime::now() < end) {
    if (::waitpid(pid, &status, WNOHANG) == pid) return status;
    ros::WallDuration(0.05).sleep();
  }
  ::kill(pid, SIGKILL);
  ::waitpid(pid, &status, 0);
  return -1;
}

// Whether node `name` (e.g. "/rec") subscribes to `topic` (e.g. "/eeg/raw").
inline bool subscribes(const std::string& name, const std::string& topic) {
  XmlRpc::XmlRpcValue args, result, payload;
  args[0] = ros::this_node::getName();
  if (!ros::master::execute("getSystemState", args, result, payload, false)) return false;
  XmlRpc::XmlRpcValue& subs = payload[1];
  for (int i = 0; i < subs.size(); ++i) {
    if (static_cast<std::string>(subs[i][0]) != topic) continue;
    for (int j = 0; j < subs[i][1].size(); ++j)
      if (static_cast<std::string>(subs[i][1][j]) == name) return true;
  }
  return false;
}

}  // namespace bla_test
