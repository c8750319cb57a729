// request_source.h: where rank 0 of the pool receives requests and sends replies.
//
// swpool's source is a ZeroMQ ROUTER socket (pool/zmq_request_source.h); the
// tests feed the serve loop from memory. The serve loop itself never sees
// ZeroMQ, so it runs on loopback threads.
#pragma once

#include <string>
#include <vector>

#include <nlohmann/json.hpp>

namespace sw {

// Envelope Definition: who sent a request; its reply goes back through it.
struct Envelope {
  std::vector<std::string> routing;  // ZeroMQ: identity frames up to the empty delimiter; in memory: the source's tokens
};

// RequestSource Interface
class RequestSource {
 public:
  virtual ~RequestSource() = default;
  // Blocks (without CPU) until the next request arrives: its header text and sender.
  virtual void receive(std::string& header, Envelope& from) = 0;
  // A request that has arrived already, without waiting; false when there is none (a
  // source that cannot tell says false, and the pool serves one request at a time).
  virtual bool try_receive(std::string& header, Envelope& from) {
    (void)header;
    (void)from;
    return false;
  }
  // Answers the request that came with `to`; an empty payload sends the header alone. The
  // payload is the source's from here on (ZeroMQ sends the frame's own bytes, no copy).
  virtual void reply(const Envelope& to, const nlohmann::json& header, std::vector<unsigned char>&& payload) = 0;
};

}  // namespace sw
