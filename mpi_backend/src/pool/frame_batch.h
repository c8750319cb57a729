// frame_batch.h: frame-parallel batches: while requests wait, one frame per rank.
//
// A pool that renders every frame with all ranks spends part of each frame with
// ranks idle (rank 0 warps, finishes and encodes; the others wait) and in
// compositing. When several clients keep the queue full, rank 0 instead hands
// each rank a waiting request of its own (Engine::renders_alone says which may
// be: no classification or encoding to build, no asked-for parallel layout).
// Every frame is then the serial image, which every merge method at any P
// equals bitwise, so a client cannot tell a batched frame by its pixels; the
// reply says it (`batch`). The ranks send their replies to rank 0, which owns
// the client socket.
#pragma once

#include <chrono>
#include <deque>
#include <string>
#include <vector>

#include "comm/communicator.h"
#include "engine/engine.h"
#include "pool/request_source.h"
#include "pool/shared_page.h"
#include "protocol/protocol.h"

namespace sw {

// WaitingRequest Definition: a request rank 0 screened and has not served yet.
struct WaitingRequest {
  std::string header;                              // as received
  Request request;                                 // parsed
  Envelope from;                                   // who asked
  std::chrono::steady_clock::time_point received;  // when rank 0 took it
  nlohmann::json note;                             // PoolOptions::resolve's note for annotate (null: none)
};

// The batch's headers as one broadcast: a count, then each length and its bytes.
void encode_batch(const std::deque<WaitingRequest>& waiting, size_t n, std::vector<uint8_t>& wire);
std::vector<std::string> decode_batch(const std::vector<uint8_t>& wire);

// A rank's reply of a batch, to rank 0 (point to point: header text, then payload).
void send_reply_to_root(Communicator& comm, const Reply& reply);
Reply receive_reply_from(Communicator& comm, int rank);

// BatchReplies Definition: the batch's replies to rank 0 without a rank spinning for them.
//
// Through MPI the rank that finished its frame first waits inside MPI for the other
// (rank q's send of its image until rank 0 receives; rank 0's receive until rank q
// sends), and Open MPI's waits poll: a quarter of rank 0's CPU at 8 clients went to
// receive_reply_from, a sixth of rank 1's to send_reply_to_root, on the two cores the
// server and the other rank share. So on one host each rank q > 0 gets a slot in
// shared memory: it writes its reply there and goes on; rank 0 sleeps on a futex
// over the slot's word until the reply is in. The slot is set up with rank q over
// MPI at its first reply (rank 0 makes the page, rank q maps it and says whether it
// could: not on another host), and removed from the file system at once. Replies
// larger than the slot, and every reply between hosts, go through MPI as before.
class BatchReplies {
 public:
  // Not collective; a slot is set up with a rank at its first reply. slot_bytes: a slot's room for
  // header and payload (address space; the pages a reply does not touch cost nothing).
  explicit BatchReplies(Communicator& comm, size_t slot_bytes = size_t(8) << 20);
  static constexpr size_t kEntries = 4;  // replies a rank q may have in its slot before rank 0 takes one
  ~BatchReplies();
  BatchReplies(const BatchReplies&) = delete;
  BatchReplies& operator=(const BatchReplies&) = delete;

  // Rank q > 0: its reply of the batch. wait_taken: sleep until rank 0 has taken it (its last frame of a batch:
  // nothing to do before the next broadcast); false when it renders another frame of the batch first (its next
  // send_to_root waits for the slot).
  void send_to_root(const Reply& reply, bool wait_taken = true);
  void wait_taken();                      // rank q > 0: until rank 0 has taken every reply it sent
  // Every rank together: every slot set up now (rank 0 with each q), not at a rank's first reply. With frames
  // claimed, rank 0 looks into the slots between its own frames, and a slot not yet set up would hold rank q's
  // first reply (and q) until rank 0's last frame of the batch.
  void connect_all();
  Reply receive_from(int rank);           // rank 0: rank q's reply (waits for it without spinning on one host)
  // Rank 0: rank q's next reply is in its shared slot now (receive_from will not wait). False while the slot is
  // not set up yet or the replies go through MPI: receive_from then waits as before.
  bool ready_from(int rank) const;
  bool shared_with(int rank) const;       // rank 0 or q: their replies go through shared memory (after the first)

 private:
  struct Slot;                            // one entry's layout (frame_batch.cpp); a peer's slot is kEntries of them
  Slot* connect(int rank);                // the slot with `rank` (set up at first use; null: MPI)
  Slot* entry(int peer, uint64_t seq) const;  // the entry of the peer's seq-th reply
  size_t stride() const;                  // bytes from one entry to the next
  Communicator& comm_;
  size_t slot_bytes_;                     // data room per entry
  std::vector<Slot*> slots_;              // by peer rank (rank 0: every q; rank q: index 0); null: MPI
  std::vector<bool> asked_;               // by peer rank: set up already (slot or MPI)
  std::vector<uint64_t> seq_;             // by peer rank: replies written (rank q) or taken (rank 0) so far
};

// FrameClaims Definition: a batch's frames taken by the ranks as they come free (one host).
//
// With a fixed share (rank q renders frames q, q + P, ...) the ranks meet at every batch's end, and
// the rank whose core is shared with other work (rank 0's with the server and its clients: the
// server's wake-ups land on the core of the rank 0 thread that woke it) holds the others up: at 8
// clients the other core was idle 14% of the time, half of that while rank 0 still rendered (perf
// sched). With claims every rank takes the batch's next frame when it is done with its last (a
// counter in shared memory), so a rank slowed down renders fewer of them; rank 0 reads who took
// each frame and answers them in arrival order.
class FrameClaims {
 public:
  // Collective. usable() only when every rank shares rank 0's host and the page could be made.
  explicit FrameClaims(Communicator& comm);
  ~FrameClaims();
  FrameClaims(const FrameClaims&) = delete;
  FrameClaims& operator=(const FrameClaims&) = delete;
  bool usable() const { return page_ != nullptr; }
  static constexpr size_t kMaxFrames = 4096;       // frames of one batch at most
  static constexpr size_t kTextBytes = 4 << 20;    // room for the headers of frames added to a running batch
  static constexpr size_t kNone = size_t(-1);      // claim(): the batch is closed and every frame taken
  static constexpr size_t kRunDry = size_t(-2);    // claim() on rank 0: every frame added so far is taken
  // Every rank, in the same order, after the batch's broadcast: the next batch starts with `frames` frames.
  void start(size_t frames);
  // This rank's next frame of the batch. Ranks q > 0 wait (asleep) while every frame is taken and rank 0 may
  // still add some; rank 0 never waits: kRunDry, then it adds (add) or closes (close).
  size_t claim();
  // Rank 0, while the batch runs: one more frame (its header as broadcast); false when it does not fit.
  bool add(const std::string& header);
  void close();                            // rank 0: no frame will be added (claims then return kNone)
  size_t frames() const;                   // frames in the batch so far (added ones included)
  std::string header(size_t k) const;      // an added frame's header (k at least the start's frames)
  // Rank q > 0: done with the batch (read every added header). Rank 0: waits until every rank q is, so that the
  // next batch may reuse the page.
  void leave();
  // Rank 0: the rank that took frame k of the current batch; -1 while not known yet (wait: until it is).
  int claimed_by(size_t k, bool wait);

 private:
  struct Page;                             // frame_batch.cpp
  void wake_claimers();                    // rank 0: after a change to the page
  Communicator& comm_;
  SharedPage mapping_;                     // the page (unmapped with the claims)
  Page* page_ = nullptr;                   // its data
  uint32_t batch_ = 0;                     // the current batch's number (every rank alike; 0: none yet)
  size_t first_ = 0;                       // its frames at the start (the broadcast's)
  size_t text_used_ = 0;                   // rank 0: bytes of added headers written in this batch
};

}  // namespace sw
