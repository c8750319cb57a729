// frame_batch.cpp: the batch's broadcast format and the replies' way to rank 0.
#include "pool/frame_batch.h"

#include <cstring>
#include <stdexcept>

namespace sw {

namespace {

constexpr int kTagReplyHeader = 32001;   // a batched frame's reply header, rank q -> 0
constexpr int kTagReplyPayload = 32002;  // its image

void put_u32(std::vector<uint8_t>& out, uint32_t v) {
  const size_t at = out.size();
  out.resize(at + sizeof v);
  std::memcpy(out.data() + at, &v, sizeof v);
}

uint32_t get_u32(const std::vector<uint8_t>& in, size_t& at) {
  if (at + sizeof(uint32_t) > in.size()) throw std::runtime_error("frame batch: truncated broadcast");
  uint32_t v;
  std::memcpy(&v, in.data() + at, sizeof v);
  at += sizeof v;
  return v;
}

}  // namespace

void encode_batch(const std::deque<WaitingRequest>& waiting, size_t n, std::vector<uint8_t>& wire) {
  wire.clear();
  put_u32(wire, static_cast<uint32_t>(n));
  for (size_t q = 0; q < n; ++q) {
    const std::string& h = waiting[q].header;
    put_u32(wire, static_cast<uint32_t>(h.size()));
    wire.insert(wire.end(), h.begin(), h.end());
  }
}

std::vector<std::string> decode_batch(const std::vector<uint8_t>& wire) {
  size_t at = 0;
  std::vector<std::string> headers(get_u32(wire, at));
  for (std::string& h : headers) {
    const uint32_t len = get_u32(wire, at);
    if (at + len > wire.size()) throw std::runtime_error("frame batch: truncated broadcast");
    h.assign(reinterpret_cast<const char*>(wire.data() + at), len);
    at += len;
  }
  return headers;
}

void send_reply_to_root(Communicator& comm, const Reply& reply) {
  const std::string h = reply.header.dump();
  comm.send(h.data(), h.size(), 0, kTagReplyHeader);
  comm.send(reply.payload.data(), reply.payload.size(), 0, kTagReplyPayload);
}

Reply receive_reply_from(Communicator& comm, int rank) {
  std::vector<uint8_t> bytes;
  comm.recv(bytes, rank, kTagReplyHeader);
  Reply out;
  out.header = nlohmann::json::parse(bytes.begin(), bytes.end());
  comm.recv(out.payload, rank, kTagReplyPayload);  // unsigned char is uint8_t: straight into the reply
  return out;
}

}  // namespace sw
