// zmq_request_source.h: rank 0's client socket: a ZeroMQ ROUTER bound to the pool's endpoint.
#pragma once

#include <string>
#include <zmq.hpp>

#include "pool/request_source.h"

namespace sw {

// ZmqRequestSource Definition: [routing frames..., empty, header] in, [routing frames..., empty, header, payload?] out.
class ZmqRequestSource final : public RequestSource {
 public:
  ZmqRequestSource(zmq::context_t& context, const std::string& endpoint);  // binds
  void receive(std::string& header, Envelope& from) override;
  void reply(const Envelope& to, const nlohmann::json& header, const std::vector<unsigned char>& payload) override;

 private:
  zmq::socket_t socket_;  // ROUTER: one client or many, each reply routed back by its envelope
};

}  // namespace sw
