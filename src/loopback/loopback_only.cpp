// libbla_loopback_only.so: preloaded (LD_PRELOAD) into the ROS processes of the demo and the
// launch files so that a ROS graph meant for this machine listens on the loopback interface
// alone.
//
// Why a preload: with ROS_HOSTNAME=localhost (or ROS_IP=127.x) rosmaster, rospy and roscpp's
// TCPROS servers already bind 127.0.0.1, but roscpp's XML-RPC server (xmlrpcpp) has no bind
// address and always listens on every interface, so each C++ node and rosout would answer
// from the network. This library wraps bind(2): a wildcard address (0.0.0.0 or ::) becomes
// the loopback address of its family, and only while the process's ROS_HOSTNAME or ROS_IP
// names the loopback (the rule roscpp itself uses for TCPROS). A user who sets ROS_IP or
// ROS_HOSTNAME to a real address has opted in to the network, and the library does nothing.
#include <arpa/inet.h>
#include <dlfcn.h>
#include <netinet/in.h>
#include <sys/socket.h>

#include <cerrno>
#include <cstdlib>
#include <cstring>

namespace {

using BindFunction = int (*)(int, const struct sockaddr*, socklen_t);

bool names_loopback(const char* address) {
  if (address == nullptr || *address == '\0') return false;
  return std::strcmp(address, "localhost") == 0 || std::strncmp(address, "127.", 4) == 0 ||
         std::strcmp(address, "::1") == 0;
}

// Decided once per process: the environment it was started with.
bool loopback_requested() {
  static const bool requested = [] {
    const char* ip = std::getenv("ROS_IP");
    const char* hostname = std::getenv("ROS_HOSTNAME");
    if (ip != nullptr && *ip != '\0') return names_loopback(ip);  // roscpp: ROS_IP wins
    return names_loopback(hostname);
  }();
  return requested;
}

BindFunction next_bind() {
  static const BindFunction next = reinterpret_cast<BindFunction>(dlsym(RTLD_NEXT, "bind"));
  return next;
}

}  // namespace

extern "C" __attribute__((visibility("default"))) int bind(int fd, const struct sockaddr* address,
                                                           socklen_t length) {
  const BindFunction real_bind = next_bind();
  if (real_bind == nullptr) {
    errno = ENOSYS;
    return -1;
  }
  if (address != nullptr && loopback_requested()) {
    if (address->sa_family == AF_INET && length >= sizeof(sockaddr_in)) {
      sockaddr_in v4;
      std::memcpy(&v4, address, sizeof v4);
      if (v4.sin_addr.s_addr == htonl(INADDR_ANY)) {
        v4.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
        return real_bind(fd, reinterpret_cast<const sockaddr*>(&v4), sizeof v4);
      }
    } else if (address->sa_family == AF_INET6 && length >= sizeof(sockaddr_in6)) {
      sockaddr_in6 v6;
      std::memcpy(&v6, address, sizeof v6);
      if (IN6_IS_ADDR_UNSPECIFIED(&v6.sin6_addr)) {
        v6.sin6_addr = in6addr_loopback;
        return real_bind(fd, reinterpret_cast<const sockaddr*>(&v6), sizeof v6);
      }
    }
  }
  return real_bind(fd, address, length);
}
