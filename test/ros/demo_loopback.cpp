// The demo keeps its ROS graph off the network: scripts/demo is started as a user would
// (no ROS_IP / ROS_HOSTNAME of their own, no display), and once it flies, every TCP socket
// that any process of the demo listens on (master, rosout, roslaunch, each node, the summary
// client) must be bound to the loopback. Also: the preload library itself rewrites a
// wildcard bind only while ROS_HOSTNAME / ROS_IP name the loopback.
#include <gtest/gtest.h>

#include <arpa/inet.h>
#include <dirent.h>
#include <netinet/in.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cctype>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <map>
#include <regex>
#include <set>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

namespace {

struct Listener {
  std::string process;
  std::string address;  // "127.0.0.1:11311", "[::1]:4321", "0.0.0.0:43955"
  bool loopback = false;
};

std::string read_file(const std::string& path) {
  std::ifstream in(path);
  std::stringstream text;
  text << in.rdbuf();
  return text.str();
}

// `root` and every process descending from it (roslaunch starts each node in a session of
// its own, so the process tree, not the session, holds the demo).
std::vector<int> process_tree(int root) {
  std::map<int, std::vector<int>> children;
  DIR* proc = opendir("/proc");
  if (proc == nullptr) return {root};
  while (dirent* entry = readdir(proc)) {
    const int pid = std::atoi(entry->d_name);
    if (pid <= 0) continue;
    const std::string stat = read_file("/proc/" + std::to_string(pid) + "/stat");
    const std::size_t close = stat.rfind(')');  // the command name may hold spaces
    if (close == std::string::npos) continue;
    std::istringstream fields(stat.substr(close + 2));
    std::string state;
    int parent = 0;
    fields >> state >> parent;
    children[parent].push_back(pid);
  }
  closedir(proc);
  std::vector<int> tree{root};
  for (std::size_t i = 0; i < tree.size(); ++i)
    for (int child : children[tree[i]]) tree.push_back(child);
  return tree;
}

std::string process_name(int pid) {
  std::string cmdline = read_file("/proc/" + std::to_string(pid) + "/cmdline");
  std::vector<std::string> args;
  std::string arg;
  for (char c : cmdline) {
    if (c == '\0') {
      args.push_back(arg);
      arg.clear();
    } else {
      arg += c;
    }
  }
  // Interpreted tools (rosmaster, roslaunch, python summary): the script, not python3.
  for (const std::string& a : args) {
    if (a.empty() || a[0] == '-' || std::isdigit(static_cast<unsigned char>(a[0]))) continue;
    const std::string base = a.substr(a.rfind('/') + 1);
    if (base.rfind("python", 0) == 0 || base == "bash" || base == "sh") continue;
    return base;
  }
  return args.empty() ? "?" : args.front();
}

std::set<std::string> socket_inodes(int pid) {
  std::set<std::string> inodes;
  const std::string dir = "/proc/" + std::to_string(pid) + "/fd";
  DIR* fds = opendir(dir.c_str());
  if (fds == nullptr) return inodes;
  while (dirent* entry = readdir(fds)) {
    char target[256];
    const ssize_t n = readlink((dir + "/" + entry->d_name).c_str(), target, sizeof target - 1);
    if (n <= 0) continue;
    target[n] = '\0';
    const std::string link(target);
    if (link.rfind("socket:[", 0) == 0) inodes.insert(link.substr(8, link.size() - 9));
  }
  closedir(fds);
  return inodes;
}

// /proc/net/tcp{,6}: "sl local_address rem_address st ... inode"; st 0A is LISTEN.
void add_listeners(int pid, const std::string& table, bool v6, const std::set<std::string>& inodes,
                   std::vector<Listener>& out) {
  std::istringstream lines(read_file("/proc/" + std::to_string(pid) + "/net/" + table));
  std::string line;
  std::getline(lines, line);  // header
  while (std::getline(lines, line)) {
    std::istringstream f(line);
    std::string slot, local, remote, state, queues, timer, retransmits, uid, timeout, inode;
    f >> slot >> local >> remote >> state >> queues >> timer >> retransmits >> uid >> timeout >> inode;
    if (state != "0A" || inodes.count(inode) == 0) continue;
    const std::string hex_address = local.substr(0, local.find(':'));
    const int port = std::stoi(local.substr(local.find(':') + 1), nullptr, 16);
    Listener l;
    l.process = process_name(pid);
    char text[INET6_ADDRSTRLEN] = {0};
    if (!v6) {
      in_addr a{};
      a.s_addr = static_cast<uint32_t>(std::stoul(hex_address, nullptr, 16));  // kernel byte order
      inet_ntop(AF_INET, &a, text, sizeof text);
      l.loopback = (ntohl(a.s_addr) >> 24) == 127;
      l.address = std::string(text) + ":" + std::to_string(port);
    } else {
      in6_addr a{};
      for (int word = 0; word < 4; ++word) {
        const uint32_t w = static_cast<uint32_t>(std::stoul(hex_address.substr(word * 8, 8), nullptr, 16));
        std::memcpy(&a.s6_addr[word * 4], &w, 4);
      }
      inet_ntop(AF_INET6, &a, text, sizeof text);
      l.loopback = IN6_IS_ADDR_LOOPBACK(&a);
      l.address = "[" + std::string(text) + "]:" + std::to_string(port);
    }
    out.push_back(l);
  }
}

std::vector<Listener> listeners_of_tree(int root) {
  std::vector<Listener> all;
  for (int pid : process_tree(root)) {
    const std::set<std::string> inodes = socket_inodes(pid);
    if (inodes.empty()) continue;
    add_listeners(pid, "tcp", false, inodes, all);
    add_listeners(pid, "tcp6", true, inodes, all);
  }
  return all;
}

int free_local_port() {
  const int fd = socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof a);
  socklen_t length = sizeof a;
  getsockname(fd, reinterpret_cast<sockaddr*>(&a), &length);
  close(fd);
  return ntohs(a.sin_port);
}

// Runs `command` under /bin/sh and returns its stdout.
std::string run_shell(const std::string& command) {
  std::string output;
  FILE* pipe = popen(command.c_str(), "r");
  if (pipe == nullptr) return output;
  char buffer[512];
  while (fgets(buffer, sizeof buffer, pipe) != nullptr) output += buffer;
  pclose(pipe);
  return output;
}

}  // namespace

// The preload on its own: a wildcard bind lands on 127.0.0.1 only while ROS_HOSTNAME or
// ROS_IP names the loopback; a real address (the user's opt-in) leaves it alone.
TEST(LoopbackPreload, RewritesWildcardBindsOnlyForALoopbackGraph) {
  const std::string bind_any =
      "/usr/bin/python3 -c \"import socket; s = socket.socket(); s.bind(('0.0.0.0', 0)); "
      "print(s.getsockname()[0])\"";
  const std::string preload = std::string("env -u ROS_IP -u ROS_HOSTNAME LD_PRELOAD=") + BLA_LOOPBACK_LIBRARY + " ";
  EXPECT_EQ(run_shell(preload + "ROS_HOSTNAME=localhost " + bind_any), "127.0.0.1\n");
  EXPECT_EQ(run_shell(preload + "ROS_IP=127.0.0.1 " + bind_any), "127.0.0.1\n");
  EXPECT_EQ(run_shell(preload + "ROS_IP=10.20.30.40 ROS_HOSTNAME=localhost " + bind_any), "0.0.0.0\n")
      << "ROS_IP (a real address) wins over ROS_HOSTNAME, as in roscpp";
  EXPECT_EQ(run_shell(preload + "ROS_HOSTNAME=robot.example.org " + bind_any), "0.0.0.0\n");
  EXPECT_EQ(run_shell(preload + bind_any), "0.0.0.0\n") << "no ROS address at all: not the preload's business";
  // An explicit address is never touched.
  EXPECT_EQ(run_shell(preload +
                      "ROS_HOSTNAME=localhost /usr/bin/python3 -c \"import socket; s = socket.socket(); "
                      "s.bind(('127.0.0.2', 0)); print(s.getsockname()[0])\""),
            "127.0.0.2\n");
}

TEST(DemoNetwork, MasterAndEveryNodeListenOnLoopbackOnly) {
  const int port = free_local_port();
  int out[2];
  ASSERT_EQ(pipe(out), 0);
  const pid_t demo = fork();
  ASSERT_GE(demo, 0);
  if (demo == 0) {
    setsid();  // one signal stops the demo's shell and what it started
    dup2(out[1], STDOUT_FILENO);
    dup2(out[1], STDERR_FILENO);
    close(out[0]);
    close(out[1]);
    // A user's shell: no address chosen, no display, a master of the demo's own.
    unsetenv("ROS_IP");
    unsetenv("ROS_HOSTNAME");
    unsetenv("DISPLAY");
    unsetenv("LD_PRELOAD");
    const std::string master = "http://localhost:" + std::to_string(port);
    setenv("ROS_MASTER_URI", master.c_str(), 1);
    const std::string demo_script = std::string(BLA_SOURCE_DIR) + "/scripts/demo";
    execl("/bin/bash", "bash", demo_script.c_str(), "--no-build", "--headless", "--seconds", "120", "--speed", "4",
          static_cast<char*>(nullptr));
    _exit(127);
  }
  close(out[1]);

  // Wait until the summary reports decisions: then every node has loaded and subscribed.
  std::string log;
  const std::regex flying(R"(\] ([1-9][0-9]*) decisions)");
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(150);
  bool flies = false;
  FILE* stream = fdopen(out[0], "r");
  char line[4096];
  while (std::chrono::steady_clock::now() < deadline && fgets(line, sizeof line, stream) != nullptr) {
    log += line;
    if (std::regex_search(std::string(line), flying)) {
      flies = true;
      break;
    }
  }
  std::vector<Listener> listeners;
  if (flies) listeners = listeners_of_tree(demo);

  // Ctrl-C as a user would; then whatever is left of the tree (nodes run in sessions of
  // their own) is killed.
  const std::vector<int> started = process_tree(demo);
  kill(-demo, SIGINT);
  int status = 0;
  for (int i = 0; i < 200 && waitpid(demo, &status, WNOHANG) == 0; ++i)
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  kill(-demo, SIGKILL);
  waitpid(demo, &status, 0);
  for (int pid : started)
    if (pid != demo) kill(pid, SIGKILL);
  fclose(stream);

  ASSERT_TRUE(flies) << "the demo never reported a decision; its output:\n" << log;
  std::map<std::string, int> per_process;
  std::ostringstream table;
  int exposed = 0;
  for (const Listener& l : listeners) {
    ++per_process[l.process];
    table << "  " << l.process << " " << l.address << (l.loopback ? "" : "   <- not loopback") << "\n";
    exposed += !l.loopback;
  }
  std::printf("demo output:\n%s\ndemo listeners (%zu):\n%s", log.c_str(), listeners.size(), table.str().c_str());
  EXPECT_EQ(exposed, 0) << table.str();
  // The master, rosout and each C++ node (XML-RPC + TCPROS) were seen, so the check covered them.
  EXPECT_GE(per_process["rosmaster"], 1) << table.str();
  for (const char* node : {"rosout", "eeg_replay", "eeg_encoder", "mapping_server", "bla_policy", "quadrotor_sim"})
    EXPECT_GE(per_process[node], 2) << node << " should listen for XML-RPC and TCPROS\n" << table.str();
}
