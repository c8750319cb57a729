// mpi_comm.h: the Communicator over MPI (library swmpi; the only code that calls MPI).
//
// This header names no MPI type, so code that holds an MpiComm needs no MPI
// headers; mpi_comm.cpp wraps an MPI communicator behind a pimpl.
//
// Sizes: MPI counts are int. Point-to-point messages of any size are sent as
// chunks of at most kMpiChunkBytes (every chunk but the last exactly that
// size, an empty chunk ending a message that is an exact multiple), received
// by probing. gatherv and alltoallv use MPI Gatherv / Alltoallv while all
// counts and displacements fit in an int, and fall back to chunked
// point-to-point exchanges beyond 2 GiB. broadcast sends its size first, then
// chunks.
#pragma once

#include <memory>

#include "comm/communicator.h"

namespace sw {

constexpr size_t kMpiChunkBytes = size_t(1) << 30;  // largest single MPI message (1 GiB)

// MpiSession Definition: MPI Init_thread (funneled) on construction, Finalize on destruction.
class MpiSession {
 public:
  MpiSession(int* argc, char*** argv);
  ~MpiSession();
  MpiSession(const MpiSession&) = delete;
  MpiSession& operator=(const MpiSession&) = delete;
};

// MpiComm Definition
class MpiComm final : public Communicator {
 public:
  // A duplicate of the world communicator (freed with the object), so our tags never meet the caller's.
  static std::unique_ptr<MpiComm> world();
  // Wraps an existing communicator: `mpi_comm` points to an MPI communicator handle; it is
  // duplicated, the caller keeps ownership of the original.
  static std::unique_ptr<MpiComm> duplicate(const void* mpi_comm);
  ~MpiComm() override;

  int rank() const override;
  int size() const override;
  void barrier() override;
  void broadcast(std::vector<uint8_t>& bytes, int root) override;
  void broadcast_without_spinning(std::vector<uint8_t>& bytes, int root, int poll_us) override;
  void gatherv(const void* data, size_t n, int root, std::vector<uint8_t>& recv, std::vector<size_t>& counts) override;
  void alltoallv(const void* send, const std::vector<size_t>& send_counts, std::vector<uint8_t>& recv,
                 std::vector<size_t>& recv_counts) override;
  void send(const void* data, size_t n, int dst, int tag) override;
  void recv(std::vector<uint8_t>& out, int src, int tag) override;
  void sendrecv(const void* data, size_t n, int dst, int send_tag, std::vector<uint8_t>& out, int src,
                int recv_tag) override;
  void allreduce(double* values, int n, ReduceOp op) override;
  void allreduce(int64_t* values, int n, ReduceOp op) override;
  using Communicator::allreduce;  // the single-value forms
  std::unique_ptr<Communicator> split(int color, int key) override;
  std::string host_name() const override;  // MPI's processor name

  // Largest single MPI message (default kMpiChunkBytes; collectives switch to
  // their point-to-point fallback above min(this, INT_MAX) bytes). Every rank
  // must set the same value; tests lower it to exercise the chunked paths.
  void set_message_limit(size_t bytes);

  // Quiet waits (on one host) that another rank's nudge ended before their sleep ran out, in this process so far.
  static uint64_t wakes_by_peers();

  struct Impl;  // mpi_comm.cpp

 private:
  explicit MpiComm(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

}  // namespace sw
