// loopback_comm.cpp: the in-process communicator: ranks are threads, messages are queued byte vectors.
#include "comm/loopback_comm.h"

#include <algorithm>
#include <array>
#include <condition_variable>
#include <cstring>
#include <deque>
#include <exception>
#include <map>
#include <mutex>
#include <stdexcept>
#include <string>
#include <thread>
#include <unistd.h>

namespace sw {

namespace {

// Reserved tags of the collectives (user tags are >= 0).
constexpr int kTagGather = -1;
constexpr int kTagBroadcast = -2;
constexpr int kTagAlltoall = -3;
constexpr int kTagReduce = -4;
constexpr int kTagSplit = -5;
constexpr int kTagBarrier = -6;

// Thrown in the ranks that were blocked when another rank failed.
struct LoopbackAborted : std::runtime_error {
  LoopbackAborted() : std::runtime_error("loopback: another rank failed") {}
};

void check_user_tag(int tag) {
  if (tag < 0 || tag > kMaxUserTag)
    throw std::invalid_argument("loopback: tag " + std::to_string(tag) + " outside [0, " +
                                std::to_string(kMaxUserTag) + "]");
}

}  // namespace

// LoopbackMailbox Definition
struct LoopbackMailbox {
  std::mutex mu;                                                  // guards everything below
  std::condition_variable cv;                                     // signalled on every post and on abort
  std::map<std::array<int, 4>, std::deque<std::vector<uint8_t>>> queues;  // (comm id, src, dst, tag) -> messages
  bool aborted = false;                                           // a rank failed: receives throw
  int next_id = 1;                                                // next communicator id (world = 0)

  void abort() {
    std::lock_guard<std::mutex> lock(mu);
    aborted = true;
    cv.notify_all();
  }
  size_t pending() {
    std::lock_guard<std::mutex> lock(mu);
    size_t n = 0;  // undelivered messages
    for (auto& q : queues) n += q.second.size();
    return n;
  }
};

LoopbackComm::LoopbackComm(std::shared_ptr<LoopbackMailbox> box, int id, int rank, int size)
    : box_(std::move(box)), id_(id), rank_(rank), size_(size) {}

LoopbackComm::~LoopbackComm() = default;

void LoopbackComm::post(const void* data, size_t n, int dst, int tag) {
  if (dst < 0 || dst >= size_) throw std::invalid_argument("loopback: destination rank " + std::to_string(dst));
  const uint8_t* p = static_cast<const uint8_t*>(data);
  std::vector<uint8_t> msg(p, p + n);
  std::lock_guard<std::mutex> lock(box_->mu);
  box_->queues[{id_, rank_, dst, tag}].push_back(std::move(msg));
  box_->cv.notify_all();
}

void LoopbackComm::take(std::vector<uint8_t>& out, int src, int tag) {
  if (src < 0 || src >= size_) throw std::invalid_argument("loopback: source rank " + std::to_string(src));
  std::unique_lock<std::mutex> lock(box_->mu);
  auto& q = box_->queues[{id_, src, rank_, tag}];
  box_->cv.wait(lock, [&] { return box_->aborted || !q.empty(); });
  if (box_->aborted) throw LoopbackAborted();
  out.assign(q.front().begin(), q.front().end());  // keeps the caller's capacity
  q.pop_front();
}

void LoopbackComm::barrier() {
  if (size_ == 1) return;
  if (rank_ == 0) {
    for (int r = 1; r < size_; ++r) take(scratch_, r, kTagBarrier);
    for (int r = 1; r < size_; ++r) post(nullptr, 0, r, kTagBarrier);
  } else {
    post(nullptr, 0, 0, kTagBarrier);
    take(scratch_, 0, kTagBarrier);
  }
}

void LoopbackComm::broadcast(std::vector<uint8_t>& bytes, int root) {
  if (size_ == 1) return;
  if (rank_ == root) {
    for (int r = 0; r < size_; ++r)
      if (r != root) post(bytes.data(), bytes.size(), r, kTagBroadcast);
    bytes_sent_ += uint64_t(bytes.size()) * (size_ - 1);
  } else {
    take(bytes, root, kTagBroadcast);
  }
}

void LoopbackComm::broadcast_without_spinning(std::vector<uint8_t>& bytes, int root, int poll_us) {
  // A loopback receive already sleeps on the mailbox's condition variable
  // until the message is posted: nothing to poll.
  broadcast(bytes, root);
}

void LoopbackComm::gatherv(const void* data, size_t n, int root, std::vector<uint8_t>& recv,
                           std::vector<size_t>& counts) {
  recv.clear();
  counts.clear();
  if (rank_ != root) {
    post(data, n, root, kTagGather);
    bytes_sent_ += n;
    return;
  }
  counts.assign(size_, 0);
  for (int r = 0; r < size_; ++r) {
    if (r == root) {
      const uint8_t* p = static_cast<const uint8_t*>(data);
      recv.insert(recv.end(), p, p + n);
      counts[r] = n;
    } else {
      take(scratch_, r, kTagGather);
      recv.insert(recv.end(), scratch_.begin(), scratch_.end());
      counts[r] = scratch_.size();
    }
  }
}

void LoopbackComm::alltoallv(const void* send, const std::vector<size_t>& send_counts, std::vector<uint8_t>& recv,
                             std::vector<size_t>& recv_counts) {
  if (int(send_counts.size()) != size_) throw std::invalid_argument("loopback alltoallv: one count per rank");
  const uint8_t* p = static_cast<const uint8_t*>(send);
  std::vector<size_t> offset(size_ + 1, 0);  // start of each destination's block in `send`
  for (int d = 0; d < size_; ++d) offset[d + 1] = offset[d] + send_counts[d];
  for (int d = 0; d < size_; ++d)
    if (d != rank_) {
      post(p + offset[d], send_counts[d], d, kTagAlltoall);
      bytes_sent_ += send_counts[d];
    }
  recv.clear();
  recv_counts.assign(size_, 0);
  for (int s = 0; s < size_; ++s) {
    if (s == rank_) {
      recv.insert(recv.end(), p + offset[s], p + offset[s + 1]);
      recv_counts[s] = send_counts[s];
    } else {
      take(scratch_, s, kTagAlltoall);
      recv.insert(recv.end(), scratch_.begin(), scratch_.end());
      recv_counts[s] = scratch_.size();
    }
  }
}

void LoopbackComm::send(const void* data, size_t n, int dst, int tag) {
  check_user_tag(tag);
  post(data, n, dst, tag);
  if (dst != rank_) bytes_sent_ += n;
}

void LoopbackComm::recv(std::vector<uint8_t>& out, int src, int tag) {
  check_user_tag(tag);
  take(out, src, tag);
}

void LoopbackComm::sendrecv(const void* data, size_t n, int dst, int send_tag, std::vector<uint8_t>& out, int src,
                            int recv_tag) {
  send(data, n, dst, send_tag);  // buffered: cannot block
  recv(out, src, recv_tag);
}

template <class T>
void LoopbackComm::reduce_impl(T* values, int n, ReduceOp op) {
  if (size_ == 1 || n <= 0) return;
  const size_t bytes = sizeof(T) * size_t(n);
  if (rank_ == 0) {
    std::vector<T> other(n);  // one contribution
    for (int r = 1; r < size_; ++r) {
      take(scratch_, r, kTagReduce);
      std::memcpy(other.data(), scratch_.data(), bytes);
      for (int e = 0; e < n; ++e) {
        if (op == ReduceOp::min) values[e] = std::min(values[e], other[e]);
        else if (op == ReduceOp::max) values[e] = std::max(values[e], other[e]);
        else values[e] += other[e];
      }
    }
    for (int r = 1; r < size_; ++r) post(values, bytes, r, kTagReduce);
  } else {
    post(values, bytes, 0, kTagReduce);
    take(scratch_, 0, kTagReduce);
    std::memcpy(values, scratch_.data(), bytes);
  }
  bytes_sent_ += bytes;
}

void LoopbackComm::allreduce(double* values, int n, ReduceOp op) { reduce_impl(values, n, op); }
void LoopbackComm::allreduce(int64_t* values, int n, ReduceOp op) { reduce_impl(values, n, op); }

std::unique_ptr<Communicator> LoopbackComm::split(int color, int key) {
  // Rank 0 collects (color, key), forms the groups and hands out (id, rank, size).
  int mine[2] = {color, key};
  int answer[3] = {-1, 0, 0};  // new communicator id, rank, size
  if (rank_ == 0) {
    std::vector<std::array<int, 3>> all(size_);  // (color, key, rank)
    all[0] = {color, key, 0};
    for (int r = 1; r < size_; ++r) {
      take(scratch_, r, kTagSplit);
      int cr[2];
      std::memcpy(cr, scratch_.data(), sizeof(cr));
      all[r] = {cr[0], cr[1], r};
    }
    std::vector<std::array<int, 3>>& sorted = all;
    std::sort(sorted.begin(), sorted.end());  // by color, then key, then rank
    std::vector<std::array<int, 3>> reply(size_, {-1, 0, 0});
    for (size_t a = 0; a < sorted.size();) {
      size_t b = a;
      while (b < sorted.size() && sorted[b][0] == sorted[a][0]) ++b;
      if (sorted[a][0] >= 0) {
        int id;
        {
          std::lock_guard<std::mutex> lock(box_->mu);
          id = box_->next_id++;
        }
        for (size_t m = a; m < b; ++m) {
          std::array<int, 3>& to = reply[size_t(sorted[m][2])];
          to[0] = id;
          to[1] = int(m - a);
          to[2] = int(b - a);
        }
      }
      a = b;
    }
    for (int r = 1; r < size_; ++r) post(reply[r].data(), sizeof(int) * 3, r, kTagSplit);
    std::memcpy(answer, reply[0].data(), sizeof(answer));
  } else {
    post(mine, sizeof(mine), 0, kTagSplit);
    take(scratch_, 0, kTagSplit);
    std::memcpy(answer, scratch_.data(), sizeof(answer));
  }
  if (answer[0] < 0) return nullptr;  // negative color: not in any group
  return std::make_unique<LoopbackComm>(box_, answer[0], answer[1], answer[2]);
}

std::string LoopbackComm::host_name() const {
  char name[256] = {};  // HOST_NAME_MAX is 64 on Linux
  if (::gethostname(name, sizeof name - 1) != 0) return "localhost";
  return name;
}

void run_loopback(int P, const std::function<void(Communicator&)>& body) {
  if (P < 1) throw std::invalid_argument("run_loopback: P must be >= 1");
  auto box = std::make_shared<LoopbackMailbox>();
  std::mutex first_mu;
  std::exception_ptr first;  // the first failure (not an abort it caused)
  auto run_rank = [&](int r) {
    try {
      LoopbackComm comm(box, 0, r, P);
      body(comm);
    } catch (const LoopbackAborted&) {
      // another rank failed first; its exception is the one reported
    } catch (...) {
      {
        std::lock_guard<std::mutex> lock(first_mu);
        if (!first) first = std::current_exception();
      }
      box->abort();
    }
  };
  std::vector<std::thread> threads;
  threads.reserve(P);
  for (int r = 0; r < P; ++r) threads.emplace_back(run_rank, r);
  for (std::thread& t : threads) t.join();
  if (first) std::rethrow_exception(first);
  // A message nobody received is a protocol bug of the algorithm under test.
  if (size_t n = box->pending())
    throw std::logic_error("run_loopback: " + std::to_string(n) + " message(s) sent but never received");
}

}  // namespace sw
