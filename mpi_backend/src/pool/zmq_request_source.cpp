// zmq_request_source.cpp: requests and replies over a ZeroMQ ROUTER socket.
#include "pool/zmq_request_source.h"

#include <zmq_addon.hpp>

namespace sw {

ZmqRequestSource::ZmqRequestSource(zmq::context_t& context, const std::string& endpoint)
    : socket_(context, zmq::socket_type::router) {
  socket_.set(zmq::sockopt::linger, 0);  // a reply to a client that left must not hold up exit
  socket_.bind(endpoint);
}

void ZmqRequestSource::receive(std::string& header, Envelope& from) {
  while (true) {
    std::vector<zmq::message_t> frames;
    if (!zmq::recv_multipart(socket_, std::back_inserter(frames))) continue;
    size_t delim = 0;  // index of the empty frame ending the routing envelope
    while (delim < frames.size() && frames[delim].size() != 0) ++delim;
    if (delim + 1 >= frames.size()) continue;  // not our framing (no delimiter or no header): drop
    from.routing.clear();
    for (size_t n = 0; n <= delim; ++n) from.routing.push_back(frames[n].to_string());
    header = frames[delim + 1].to_string();
    return;
  }
}

void ZmqRequestSource::reply(const Envelope& to, const nlohmann::json& header,
                             const std::vector<unsigned char>& payload) {
  for (const std::string& frame : to.routing) socket_.send(zmq::buffer(frame), zmq::send_flags::sndmore);
  const std::string h = header.dump();
  const bool more = !payload.empty();
  socket_.send(zmq::buffer(h), more ? zmq::send_flags::sndmore : zmq::send_flags::none);
  if (more) socket_.send(zmq::buffer(payload), zmq::send_flags::none);
}

}  // namespace sw
