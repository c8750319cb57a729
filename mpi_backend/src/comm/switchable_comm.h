// switchable_comm.h: a communicator that is either a whole group of ranks or this rank alone.
//
// The rank pool renders a frame with every rank together, or, while several
// requests wait, one frame per rank (frame-parallel batches, pool/pool_loop.h).
// The engine keeps one set of resident data either way, so it talks through
// this switch: `alone()` re-points every call at a one-rank communicator split
// off the group, and the scope's end points it back.
#pragma once

#include "comm/communicator.h"

namespace sw {

// SwitchableComm Definition
class SwitchableComm final : public Communicator {
 public:
  // Collective over `group` (it splits off this rank's one-rank communicator).
  explicit SwitchableComm(Communicator& group);

  // AloneScope Definition: while it lives, the switch is this rank alone.
  class AloneScope {
   public:
    explicit AloneScope(SwitchableComm& c) : c_(c), was_(c.active_) { c.active_ = c.alone_.get(); }
    ~AloneScope() { c_.active_ = was_; }
    AloneScope(const AloneScope&) = delete;
    AloneScope& operator=(const AloneScope&) = delete;

   private:
    SwitchableComm& c_;
    Communicator* was_;  // restored at the end of the scope
  };
  bool is_alone() const { return active_ == alone_.get(); }
  Communicator& group() { return group_; }  // the whole group, whatever the switch says

  int rank() const override { return active_->rank(); }
  int size() const override { return active_->size(); }
  void barrier() override { active_->barrier(); }
  void broadcast(std::vector<uint8_t>& bytes, int root) override;
  void broadcast_without_spinning(std::vector<uint8_t>& bytes, int root, int poll_us) override;
  void gatherv(const void* data, size_t n, int root, std::vector<uint8_t>& recv, std::vector<size_t>& counts) override;
  void alltoallv(const void* send, const std::vector<size_t>& send_counts, std::vector<uint8_t>& recv,
                 std::vector<size_t>& recv_counts) override;
  void send(const void* data, size_t n, int dst, int tag) override;
  void recv(std::vector<uint8_t>& out, int src, int tag) override { active_->recv(out, src, tag); }
  void sendrecv(const void* data, size_t n, int dst, int send_tag, std::vector<uint8_t>& out, int src,
                int recv_tag) override;
  void allreduce(double* values, int n, ReduceOp op) override;
  void allreduce(int64_t* values, int n, ReduceOp op) override;
  using Communicator::allreduce;  // the single-value forms
  std::unique_ptr<Communicator> split(int color, int key) override { return active_->split(color, key); }
  std::string host_name() const override { return group_.host_name(); }

 private:
  // Runs a call on the active communicator and adds the payload bytes it sent to this one's count.
  template <class Fn>
  void counted(Fn fn);

  Communicator& group_;                   // the pool's ranks
  std::unique_ptr<Communicator> alone_;   // this rank by itself
  Communicator* active_;                  // where calls go: &group_ or alone_
};

}  // namespace sw
