// Helpers for the rostest clients that start nodes themselves (to stop them, kill them, or
// start them on files the test has just written): spawn, stop with a signal, wait for a
// condition, and ask the master who subscribes to a topic.
#pragma once

#include <XmlRpcValue.h>
#include <fcntl.h>
#include <ros/master.h>
#include <ros/ros.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <functional>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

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

struct NodeRun {
  int exit_code = -1;  // -1: killed after the timeout
  std::string err;
};

// Runs `binary` with ROS arguments (same master, the test's namespace) and extra environment
// ("NAME=value"), stdout to /dev/null; its exit code and stderr, or -1 when it was killed
// after `timeout_s`.
inline NodeRun run_binary(const std::string& binary, const std::vector<std::string>& ros_args,
                          const std::vector<std::string>& env, double timeout_s) {
  int pipe_fd[2];
  if (pipe(pipe_fd) != 0) return {};
  const pid_t pid = fork();
  if (pid == 0) {
    dup2(pipe_fd[1], STDERR_FILENO);
    const int devnull = open("/dev/null", O_WRONLY);
    dup2(devnull, STDOUT_FILENO);
    close(pipe_fd[0]);
    for (const std::string& e : env) putenv(const_cast<char*>(e.c_str()));
    std::vector<std::string> args = {binary};
    args.insert(args.end(), ros_args.begin(), ros_args.end());
    std::vector<char*> argv;
    for (auto& a : args) argv.push_back(a.data());
    argv.push_back(nullptr);
    execv(argv[0], argv.data());
    _exit(127);
  }
  close(pipe_fd[1]);
  fcntl(pipe_fd[0], F_SETFL, O_NONBLOCK);
  NodeRun out;
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::duration<double>(timeout_s);
  int status = 0;
  bool exited = false;
  char buf[4096];
  while (true) {
    ssize_t n;
    while ((n = read(pipe_fd[0], buf, sizeof buf)) > 0) out.err.append(buf, static_cast<std::size_t>(n));
    if (exited) break;
    if (waitpid(pid, &status, WNOHANG) == pid) {
      exited = true;
      continue;
    }
    if (std::chrono::steady_clock::now() > deadline) {
      kill(pid, SIGKILL);
      waitpid(pid, &status, 0);
      close(pipe_fd[0]);
      return out;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  close(pipe_fd[0]);
  out.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
  return out;
}

// The non-empty lines of `text`.
inline std::vector<std::string> lines_of(const std::string& text) {
  std::vector<std::string> out;
  std::istringstream in(text);
  std::string line;
  while (std::getline(in, line))
    if (!line.empty()) out.push_back(line);
  return out;
}

}  // namespace bla_test
