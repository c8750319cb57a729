// pool_loop.cpp: the serve loop: rank 0 screens each request; the pool handles it together, or a batch one per rank.
#include "pool/pool_loop.h"

#include <algorithm>
#include <chrono>
#include <deque>
#include <memory>
#include <optional>
#include <stdexcept>

#include "pool/frame_batch.h"

namespace sw {

namespace {

// A ping's answer (null for any other request).
std::optional<nlohmann::json> ping_reply(const Request& r, int ranks) {
  if (r.type != RequestType::ping) return std::nullopt;
  nlohmann::json h = ok_reply(r.id, r.type);
  h["ranks"] = ranks;
  return h;
}

}  // namespace

std::optional<nlohmann::json> immediate_reply(const std::string& header, int ranks) {
  Request r;
  try {
    r = parse_request(header, ranks);
  } catch (const ProtocolError&) {
    return std::nullopt;  // the serve loop answers it with the error
  }
  return ping_reply(r, ranks);
}

namespace {

using Clock = std::chrono::steady_clock;

// Rank 0: queues `header` when the pool must handle it; answers pings and
// requests it refuses (bad header, unknown data set) itself.
void screen(Communicator& comm, RequestSource& source, const PoolOptions& opt, const std::string& header,
            const Envelope& from, std::deque<WaitingRequest>& waiting) {
  try {
    Request r = parse_request(header, comm.size());  // once (a ping's test parsed it too: 3% of rank 0 at 8 clients)
    if (std::optional<nlohmann::json> h = ping_reply(r, comm.size())) {
      source.reply(from, *h, {});
      return;
    }
    if (opt.catalog && (r.type == RequestType::render || r.type == RequestType::load)) opt.catalog->resolve(r.dataset);
    std::string text = header;
    nlohmann::json note = opt.resolve ? opt.resolve(r, text) : nlohmann::json(nullptr);
    waiting.push_back({std::move(text), std::move(r), from, Clock::now(), std::move(note)});
  } catch (const ProtocolError& e) {
    source.reply(from, error_reply(request_id_of(header), e), {});
  }
}

// Rank 0: blocks until a request waits; then, while the waiting ones may all go
// alone, takes what else has arrived, up to one per rank. Returns the next batch's
// size: the leading run renders_alone accepts (each request asked once), or 1 (the
// front request, for all ranks together) when that run is shorter than 2. Returns 0
// (an empty batch) instead of going idle while the other ranks were woken early for
// a request rank 0 then answered itself (comm/idle_wait.h): they leave the broadcast.
size_t gather_batch(Communicator& comm, RequestSource& source, const PoolOptions& opt,
                    std::deque<WaitingRequest>& waiting, bool claims) {
  std::string header;  // the request as received
  Envelope from;       // who asked
  while (waiting.empty()) {
    if (opt.idle.wake && opt.idle.wake->woken_early()) {  // for a request waiting already, or refused
      if (!source.try_receive(header, from)) return 0;
    } else {
      source.receive(header, from);
    }
    screen(comm, source, opt, header, from, waiting);
  }
  const size_t ranks = static_cast<size_t>(comm.size());
  const size_t most = ranks * static_cast<size_t>(std::max(1, opt.batch_rounds));  // a batch's frames at most
  size_t alone = 0;  // leading waiting requests that may go alone
  auto count_alone = [&] {
    while (opt.renders_alone && alone < waiting.size() && alone < most && opt.renders_alone(waiting[alone].request))
      ++alone;
  };
  count_alone();
  while (alone == waiting.size() && waiting.size() < most && source.try_receive(header, from)) {
    screen(comm, source, opt, header, from, waiting);
    count_alone();
  }
  if (alone > ranks && !claims) return alone / ranks * ranks;  // whole rounds: a short last round would idle ranks
  return alone >= 2 ? alone : 1;
}

// Rank 0: sends a reply with the pool's own time in it: the whole request as rank 0
// saw it, screening, waiting, broadcast and parsing included (what the server's round
// trip adds on top of it is the transport).
void answer(RequestSource& source, const PoolOptions& opt, const WaitingRequest& w, Reply& reply) {
  if (opt.annotate) opt.annotate(w.request, w.note, reply.header);
  if (reply.header.contains("timings_ms"))
    reply.header["timings_ms"]["pool"] = std::chrono::duration<double, std::milli>(Clock::now() - w.received).count();
  source.reply(w.from, reply.header, std::move(reply.payload));
}

// Rank 0's answers to a batch's frames, in arrival order: its own replies once it has rendered them, the other
// ranks' from their reply slots, each as soon as it and every earlier one are in.
struct BatchAnswers {
  RequestSource* source;                  // rank 0's (null on the others, which answer nothing)
  const PoolOptions& opt;
  const std::deque<WaitingRequest>& waiting;
  BatchReplies& replies;
  std::vector<std::optional<Reply>> own;  // rank 0's own replies not yet sent, by batch index
  size_t next = 0;                        // the next index to answer

  // Answers frames next .. upto - 1 while they are in; rank_of(k, wait): who renders frame k (-1: not known
  // yet). `wait`: for the other ranks' replies (the batch's end) instead of stopping at one not in yet.
  template <class RankOf>
  void answer_ready(size_t upto, bool wait, RankOf rank_of) {
    for (; next < upto; ++next) {
      const int q = rank_of(next, wait);
      if (q < 0) return;  // not taken yet
      if (q == 0) {
        if (!own[next]) return;  // rank 0 renders it now (or is about to)
        answer(*source, opt, waiting[next], *own[next]);
        own[next].reset();
        continue;
      }
      if (!wait && !replies.ready_from(q)) return;
      Reply theirs = replies.receive_from(q);  // q's replies come in the order it rendered them
      answer(*source, opt, waiting[next], theirs);
    }
  }
};

// Every rank takes the batch's next frame when it is done with its last (FrameClaims) and sends it on; rank 0
// answers them all in arrival order between its own frames, each as soon as it and every earlier one are in.
// While the batch runs, rank 0 adds the renders that arrived meanwhile (between its own frames), so a rank that
// is done does not wait for the batch's last frame and the next broadcast; it closes the batch when nothing more
// may go alone. Every rank then notes the added frames too (opt.note_alone, in order). Returns the batch's frames.
size_t serve_claimed_batch(Communicator& comm, const std::vector<Request>& batch, const PoolOptions& opt,
                           RequestSource* source, std::deque<WaitingRequest>& waiting, BatchReplies& replies,
                           FrameClaims& claims) {
  const bool root = comm.rank() == 0;
  const size_t n0 = batch.size();
  opt.note_alone(batch);
  claims.start(n0);
  replies.connect_all();  // the first batch's slots (after that, nothing)
  BatchAnswers answers{source, opt, waiting, replies, {}, 0};  // used on rank 0
  std::vector<int> who;                   // rank 0: who took each frame (-1: not known yet)
  size_t added = n0;                      // rank 0: frames in the batch (the broadcast's and those added)
  bool closing = false;                   // rank 0: a request that may not go alone waits: add nothing more
  auto answer_ready = [&](bool wait) {
    answers.answer_ready(added, wait, [&](size_t k, bool w) {
      if (who[k] < 0) who[k] = claims.claimed_by(k, w);
      return who[k];
    });
  };
  // Rank 0: what arrived meanwhile, screened; the renders that may go alone added to the batch. True: some were.
  auto add_arrived = [&] {
    std::string header;
    Envelope from;
    while (source->try_receive(header, from)) screen(comm, *source, opt, header, from, waiting);
    const size_t before = added;
    while (!closing && added < waiting.size()) {
      if (!opt.renders_alone(waiting[added].request) || !claims.add(waiting[added].header)) {
        closing = true;  // it goes after this batch, in arrival order
        break;
      }
      ++added;
      answers.own.emplace_back();
      who.push_back(-1);
    }
    return added > before;
  };
  if (root) {
    answers.own.resize(n0);
    who.assign(n0, -1);
  }
  std::vector<Request> later;  // rank q: the added frames' requests, parsed once
  auto request_of = [&](size_t k) -> const Request& {
    if (k < n0) return batch[k];
    if (root) return waiting[k].request;
    while (later.size() <= k - n0) later.push_back(parse_request(claims.header(n0 + later.size()), comm.size()));
    return later[k - n0];
  };
  while (true) {
    const size_t k = claims.claim();
    if (k == FrameClaims::kNone) break;
    if (k == FrameClaims::kRunDry) {  // rank 0 only
      if (!add_arrived()) claims.close();
      continue;
    }
    Reply mine = opt.render_claimed(request_of(k), std::max<size_t>(claims.frames(), 2));
    if (!root) {
      replies.send_to_root(mine, false);
      continue;
    }
    answers.own[k] = std::move(mine);
    answer_ready(false);
    add_arrived();
  }
  const size_t frames = claims.frames();
  if (root) {
    answer_ready(true);
    claims.leave();  // every rank has read the added headers: the next batch may write its own
  } else {
    if (frames > n0) request_of(frames - 1);  // every added header read before leaving
    claims.leave();
    replies.wait_taken();  // asleep, not in the wake signal's spin, until rank 0 has them all (send_to_root)
  }
  if (frames > n0) {
    std::vector<Request> rest;
    for (size_t k = n0; k < frames; ++k) rest.push_back(request_of(k));
    opt.note_alone(rest);
  }
  return frames;
}

// Every rank renders its own requests of the batch, one per round of P (rank q: q, q + P, ...), and sends each on
// as it is done; rank 0 answers them all in arrival order, each as soon as it and every earlier one are in.
void serve_batch(Communicator& comm, const std::vector<Request>& batch, const PoolOptions& opt, RequestSource* source,
                 const std::deque<WaitingRequest>& waiting, BatchReplies& replies) {
  const size_t P = static_cast<size_t>(comm.size());
  const size_t me = static_cast<size_t>(comm.rank());
  const size_t n = batch.size();
  BatchAnswers answers{source, opt, waiting, replies, {}, 0};  // used on rank 0
  auto fixed_share = [P](size_t k, bool) { return static_cast<int>(k % P); };  // rank q: q, q + P, ...
  if (me == 0) answers.own.resize(n);
  for (size_t first = 0; first < n; first += P) {
    const std::vector<Request> round(batch.begin() + static_cast<long>(first),
                                     batch.begin() + static_cast<long>(std::min(n, first + P)));
    Reply mine = opt.handle_alone(round);
    if (me != 0) {
      const bool last = first + P + me >= n;  // no frame of mine in a later round
      if (me < round.size()) replies.send_to_root(mine, last);
      continue;
    }
    answers.own[first] = std::move(mine);
    answers.answer_ready(first + 1, false, fixed_share);  // its own, once the earlier ones are in
  }
  if (me == 0) answers.answer_ready(n, true, fixed_share);
}

}  // namespace

void serve_requests(Communicator& comm, const RequestHandler& handle, RequestSource* source, const PoolOptions& opt) {
  const bool root = comm.rank() == 0;
  if (root && !source) throw std::invalid_argument("serve_requests: rank 0 needs a request source");
  std::deque<WaitingRequest> waiting;  // rank 0: screened requests not yet served, in arrival order
  std::vector<uint8_t> wire;           // the next batch's headers, broadcast from rank 0
  std::vector<Request> batch;          // the same, parsed
  BatchReplies replies(comm);          // the batches' replies to rank 0 (pool/frame_batch.h)
  std::unique_ptr<FrameClaims> claims;  // frames taken as ranks come free (null or unusable: the fixed share)
  if (opt.note_alone && opt.render_claimed && opt.renders_alone) claims = std::make_unique<FrameClaims>(comm);
  const bool claiming = claims && claims->usable();
  while (true) {
    if (root) {
      encode_batch(waiting, gather_batch(comm, *source, opt, waiting, claiming), wire);
    }
    comm.broadcast_idle(wire, 0, opt.idle);
    batch.clear();
    for (const std::string& h : decode_batch(wire))  // valid: rank 0 checked it (and parsed it already)
      batch.push_back(root ? waiting[batch.size()].request : parse_request(h, comm.size()));
    if (batch.empty()) continue;  // an early wake-up taken back (gather_batch)
    if (batch.size() == 1) {
      Reply reply = handle(batch[0]);
      if (root) answer(*source, opt, waiting.front(), reply);
    } else if (claiming) {
      const size_t frames = serve_claimed_batch(comm, batch, opt, source, waiting, replies, *claims);
      if (root) waiting.erase(waiting.begin(), waiting.begin() + static_cast<long>(frames - batch.size()));  // added
    } else {
      serve_batch(comm, batch, opt, source, waiting, replies);
    }
    if (root) waiting.erase(waiting.begin(), waiting.begin() + static_cast<long>(batch.size()));
    if (batch.size() == 1 && batch[0].type == RequestType::shutdown) return;
  }
}

}  // namespace sw
