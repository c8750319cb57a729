// switchable_comm.cpp: forwarding to the group or to this rank alone, bytes counted.
#include "comm/switchable_comm.h"

namespace sw {

SwitchableComm::SwitchableComm(Communicator& group)
    : group_(group), alone_(group.split(group.rank(), 0)), active_(&group) {}

template <class Fn>
void SwitchableComm::counted(Fn fn) {
  const uint64_t before = active_->bytes_sent();
  fn(*active_);
  bytes_sent_ += active_->bytes_sent() - before;
}

void SwitchableComm::broadcast(std::vector<uint8_t>& bytes, int root) {
  counted([&](Communicator& c) { c.broadcast(bytes, root); });
}
void SwitchableComm::broadcast_without_spinning(std::vector<uint8_t>& bytes, int root, int poll_us) {
  counted([&](Communicator& c) { c.broadcast_without_spinning(bytes, root, poll_us); });
}
void SwitchableComm::gatherv(const void* data, size_t n, int root, std::vector<uint8_t>& recv,
                             std::vector<size_t>& counts) {
  counted([&](Communicator& c) { c.gatherv(data, n, root, recv, counts); });
}
void SwitchableComm::alltoallv(const void* send, const std::vector<size_t>& send_counts, std::vector<uint8_t>& recv,
                               std::vector<size_t>& recv_counts) {
  counted([&](Communicator& c) { c.alltoallv(send, send_counts, recv, recv_counts); });
}
void SwitchableComm::send(const void* data, size_t n, int dst, int tag) {
  counted([&](Communicator& c) { c.send(data, n, dst, tag); });
}
void SwitchableComm::sendrecv(const void* data, size_t n, int dst, int send_tag, std::vector<uint8_t>& out, int src,
                              int recv_tag) {
  counted([&](Communicator& c) { c.sendrecv(data, n, dst, send_tag, out, src, recv_tag); });
}
void SwitchableComm::allreduce(double* values, int n, ReduceOp op) {
  counted([&](Communicator& c) { c.allreduce(values, n, op); });
}
void SwitchableComm::allreduce(int64_t* values, int n, ReduceOp op) {
  counted([&](Communicator& c) { c.allreduce(values, n, op); });
}

}  // namespace sw
