// pool_loop_test.cpp: the serve loop on loopback ranks: order, pings, refused requests, shutdown, idle wake-up,
// frame-parallel batches.
//
// Rank 0 reads from an in-memory request source; the handler stands in for
// the engine and logs which rank handled which request. Every test runs at
// P = 1..4, both with a wake-up signal (a stand-in for swpool's futex signal,
// which counts how often rank 0 woke the others) and with the
// communicator's own idle wait.
#include "pool/pool_loop.h"

#include <gtest/gtest.h>

#include <chrono>
#include <condition_variable>
#include <ctime>
#include <deque>
#include <exception>
#include <functional>
#include <mutex>
#include <atomic>
#include <stdexcept>
#include <set>
#include <thread>

#include "comm/loopback_comm.h"
#include "test_paths.h"

namespace sw {
namespace {

using namespace std::chrono_literals;

constexpr auto kPatience = 10s;  // longest wait for anything before a test fails instead of hanging

// MemoryClients Definition: requests queued by the test, replies recorded in the order they were sent.
class MemoryClients final : public RequestSource {
 public:
  struct Answer {
    std::string client;                 // who the reply went to
    nlohmann::json header;              // reply header
    std::vector<unsigned char> payload; // reply payload
  };

  void send(const std::string& client, const nlohmann::json& header) { send(client, header.dump()); }
  void send(const std::string& client, const std::string& header) {
    if (on_arrival) on_arrival();  // as swpool's socket thread raises the early wake-up before it hands a request on
    std::lock_guard<std::mutex> lock(mu_);
    requests_.push_back({client, header});
    cv_.notify_all();
  }
  std::function<void()> on_arrival;  // set before the pool starts (null: nothing)
  void receive(std::string& header, Envelope& from) override {
    std::unique_lock<std::mutex> lock(mu_);
    if (!cv_.wait_for(lock, kPatience, [&] { return !requests_.empty(); }))
      throw std::runtime_error("MemoryClients: no request arrived");
    from.routing = {requests_.front().first};
    header = requests_.front().second;
    requests_.pop_front();
  }
  bool try_receive(std::string& header, Envelope& from) override {
    std::lock_guard<std::mutex> lock(mu_);
    if (requests_.empty()) return false;
    from.routing = {requests_.front().first};
    header = requests_.front().second;
    requests_.pop_front();
    return true;
  }
  void reply(const Envelope& to, const nlohmann::json& header, std::vector<unsigned char>&& payload) override {
    std::lock_guard<std::mutex> lock(mu_);
    answers_.push_back({to.routing.at(0), header, std::move(payload)});
    cv_.notify_all();
  }
  // The replies so far, once there are n of them (or kPatience has passed).
  std::vector<Answer> wait_for_answers(size_t n) {
    std::unique_lock<std::mutex> lock(mu_);
    cv_.wait_for(lock, kPatience, [&] { return answers_.size() >= n; });
    return answers_;
  }
  std::vector<Answer> answers() { return wait_for_answers(0); }
  size_t unread() {
    std::lock_guard<std::mutex> lock(mu_);
    return requests_.size();
  }

 private:
  std::mutex mu_;                                           // guards both queues
  std::condition_variable cv_;                              // a request or a reply arrived
  std::deque<std::pair<std::string, std::string>> requests_;  // (client, header) not yet received
  std::vector<Answer> answers_;                             // replies sent
};

// WakeBoard Definition: the wake-ups rank 0 raised; each rank's BoardWake waits for the next one it has not seen
// (what a ZeroMQ SUB socket does with the PUB's messages).
// Early wake-ups follow FutexWakeSignal's rule: one wake-up per broadcast, raised by whichever of
// wake_early and wake comes first.
struct WakeBoard {
  std::mutex mu;                // guards everything below
  std::condition_variable cv;   // signalled on every wake-up
  int raised = 0;               // wake-ups so far
  int broadcasts = 0;           // wake() calls: broadcasts rank 0 began
  bool early = false;           // an early wake-up no broadcast has taken yet
  std::vector<int> consumed = std::vector<int>(8, 0);  // per rank: wake-ups it waited for
  void raise() {
    ++raised;
    cv.notify_all();
  }
  void wake_early() {
    std::lock_guard<std::mutex> lock(mu);
    if (!early) raise();
    early = true;
  }
};

class BoardWake final : public WakeSignal {
 public:
  BoardWake(WakeBoard& board, int rank) : board_(board), rank_(rank) {}
  void wake() override {
    std::lock_guard<std::mutex> lock(board_.mu);
    ++board_.broadcasts;
    if (!board_.early) board_.raise();
    board_.early = false;
  }
  void wait() override {
    std::unique_lock<std::mutex> lock(board_.mu);
    if (!board_.cv.wait_for(lock, kPatience, [&] { return board_.raised > seen_; }))
      throw std::runtime_error("BoardWake: never woken");
    ++seen_;
    board_.consumed.at(rank_) = seen_;
  }
  void wake_early() override { board_.wake_early(); }
  bool woken_early() const override {
    std::lock_guard<std::mutex> lock(board_.mu);
    return board_.early;
  }

 private:
  WakeBoard& board_;
  int rank_;      // whose end this is
  int seen_ = 0;  // wake-ups this rank has consumed
};

// HandlerLog Definition: per rank, the request ids its handler saw, in call order.
struct HandlerLog {
  std::mutex mu;                              // guards everything below
  std::condition_variable cv;                 // signalled on every call
  std::vector<std::vector<std::string>> ids;  // per rank: ids handled, in order
  explicit HandlerLog(int P) : ids(P) {}
  void add(int rank, const std::string& id) {
    std::lock_guard<std::mutex> lock(mu);
    ids[rank].push_back(id);
    cv.notify_all();
  }
  std::vector<std::string> of(int rank) {
    std::lock_guard<std::mutex> lock(mu);
    return ids[rank];
  }
  // Waits (at most kPatience) until every rank has handled n requests: rank 0
  // replies as soon as it is done, the others may still be handling.
  void wait_until_each_handled(size_t n) {
    std::unique_lock<std::mutex> lock(mu);
    cv.wait_for(lock, kPatience, [&] {
      for (const auto& v : ids)
        if (v.size() < n) return false;
      return true;
    });
  }
};

// A request id as the handler log keeps it: strings as they are, anything else as JSON.
std::string id_text(const nlohmann::json& id) { return id.is_string() ? id.get<std::string>() : id.dump(); }

double thread_cpu_seconds() {
  timespec t{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);
  return double(t.tv_sec) + 1e-9 * double(t.tv_nsec);
}

// PoolRun Definition: P loopback ranks serving `clients` on a thread of their own, until shutdown.
struct PoolRun {
  int P;                                      // ranks
  bool with_wake;                             // a wake-up signal (else the communicator's own idle wait)
  MemoryClients clients;                      // rank 0's request source
  WakeBoard board;                            // wake-ups raised (with_wake only)
  HandlerLog log{P};                          // handler calls
  DatasetCatalog catalog{{test::source_dir() + "/data"}};  // knows "cthead"
  std::vector<double> idle_cpu = std::vector<double>(P, -1);  // per rank: CPU seconds until its first handler call
  std::thread thread;                         // runs the ranks
  std::exception_ptr failure;                 // what run_loopback threw

  bool batches = false;                       // frame-parallel batches of renders whose id starts with "alone"
  HandlerLog alone_log{P};                    // handle_alone calls: per rank, the request it rendered
  int batch_rounds = 1;                       // PoolOptions::batch_rounds
  std::function<void(int rank, const std::string& id)> before_alone;  // runs in handle_alone before it answers
  bool claims = false;                        // frames taken as ranks come free (note_alone + render_claimed)
  HandlerLog noted_log{P};                    // note_alone calls: per rank, each batch's ids joined by ","

  PoolRun(int ranks, bool wake) : P(ranks), with_wake(wake) {}
  ~PoolRun() {
    if (thread.joinable()) thread.join();
  }

  void start() {
    thread = std::thread([this] {
      try {
        run_loopback(P, [this](Communicator& comm) { serve(comm); });
      } catch (...) {
        failure = std::current_exception();
      }
    });
  }
  // Waits for every rank to return; rethrows a rank's failure.
  void join() {
    thread.join();
    if (failure) std::rethrow_exception(failure);
  }

 private:
  void serve(Communicator& comm) {
    const int rank = comm.rank();
    const double cpu_at_start = thread_cpu_seconds();
    BoardWake wake(board, rank);  // this rank's end of the wake-up channel
    PoolOptions opt;
    opt.catalog = &catalog;
    if (with_wake) opt.idle.wake = &wake;
    opt.batch_rounds = batch_rounds;
    // Stands in for Engine::handle: every rank answers, only rank 0's reply is sent.
    auto handle = [&](const Request& r) {
      if (idle_cpu[rank] < 0) idle_cpu[rank] = thread_cpu_seconds() - cpu_at_start;  // read after log.add
      const std::string id = id_text(r.id);
      log.add(rank, id);
      Reply reply;
      reply.header = ok_reply(r.id, r.type);
      reply.header["answered_by"] = rank;
      reply.payload.assign(id.begin(), id.end());
      return reply;
    };
    // Stands in for Engine::renders_alone / handle_alone: rank q answers batch[q].
    if (batches) {
      opt.renders_alone = [](const Request& r) { return id_text(r.id).rfind("alone", 0) == 0; };
      opt.handle_alone = [&](const std::vector<Request>& batch) {
        Reply reply;
        if (rank >= static_cast<int>(batch.size())) return reply;
        const std::string id = id_text(batch[rank].id);
        if (before_alone) before_alone(rank, id);
        alone_log.add(rank, id + "/" + std::to_string(batch.size()));
        reply.header = ok_reply(batch[rank].id, batch[rank].type);
        reply.header["answered_by"] = rank;
        reply.payload.assign(id.begin(), id.end());
        return reply;
      };
    }
    // Stand in for Engine::note_alone / render_alone: every rank notes each batch; a rank renders what it took.
    if (batches && claims) {
      opt.note_alone = [&](const std::vector<Request>& batch) {
        std::string all;
        for (const Request& r : batch) all += (all.empty() ? "" : ",") + id_text(r.id);
        noted_log.add(rank, all);
      };
      opt.render_claimed = [&](const Request& r, size_t frames) {
        const std::string id = id_text(r.id);
        if (before_alone) before_alone(rank, id);
        EXPECT_GE(frames, 2u);
        alone_log.add(rank, id);  // the batch's frames so far (frames) grow while it runs: not logged
        Reply reply;
        reply.header = ok_reply(r.id, r.type);
        reply.header["answered_by"] = rank;
        reply.payload.assign(id.begin(), id.end());
        return reply;
      };
    }
    serve_requests(comm, handle, rank == 0 ? &clients : nullptr, opt);
  }
};

nlohmann::json request(const std::string& type, const nlohmann::json& id) { return {{"v", 1}, {"type", type}, {"id", id}}; }
nlohmann::json load(const std::string& id, const std::string& dataset) {
  nlohmann::json r = request("load", id);
  r["dataset"] = dataset;
  return r;
}

// Runs `body` for every P and both idle waits, with a label for failures.
template <class Body>
void for_every_pool(Body body) {
  for (bool with_wake : {true, false})
    for (int P : {1, 2, 3, 4}) {
      SCOPED_TRACE("P=" + std::to_string(P) + (with_wake ? " wake signal" : " communicator wait"));
      body(P, with_wake);
    }
}

TEST(PoolLoop, ServesRequestsInArrivalOrder) {
  for_every_pool([](int P, bool with_wake) {
    PoolRun pool(P, with_wake);
    const std::vector<std::string> ids = {"a", "b", "c", "d", "e"};
    pool.clients.send("client-1", request("status", "a"));
    pool.clients.send("client-2", load("b", "cthead"));
    pool.clients.send("client-1", request("status", "c"));
    pool.clients.send("client-3", load("d", "cthead"));
    pool.clients.send("client-2", request("shutdown", "e"));
    pool.start();
    pool.join();
    for (int r = 0; r < P; ++r) EXPECT_EQ(pool.log.of(r), ids) << "rank " << r;
    const auto answers = pool.clients.answers();
    ASSERT_EQ(answers.size(), ids.size());
    const std::vector<std::string> to = {"client-1", "client-2", "client-1", "client-3", "client-2"};
    for (size_t n = 0; n < ids.size(); ++n) {
      EXPECT_EQ(answers[n].header["id"], ids[n]);
      EXPECT_EQ(answers[n].header["ok"], true);
      EXPECT_EQ(answers[n].header["answered_by"], 0);  // rank 0's reply, not another rank's
      EXPECT_EQ(answers[n].client, to[n]);
      EXPECT_EQ(std::string(answers[n].payload.begin(), answers[n].payload.end()), ids[n]);
    }
    if (with_wake) {
      EXPECT_EQ(pool.board.raised, int(ids.size()));
    }
  });
}

TEST(PoolLoop, PingIsAnsweredByRankZeroAlone) {
  for_every_pool([](int P, bool with_wake) {
    PoolRun pool(P, with_wake);
    pool.clients.send("c", request("ping", 7));
    pool.clients.send("c", request("status", "s"));
    pool.clients.send("c", request("ping", "p"));
    pool.clients.send("c", request("shutdown", "z"));
    pool.start();
    pool.join();
    for (int r = 0; r < P; ++r) EXPECT_EQ(pool.log.of(r), (std::vector<std::string>{"s", "z"})) << "rank " << r;
    const auto answers = pool.clients.answers();
    ASSERT_EQ(answers.size(), 4u);
    for (int n : {0, 2}) {
      EXPECT_EQ(answers[n].header["ok"], true);
      EXPECT_EQ(answers[n].header["type"], "ping");
      EXPECT_EQ(answers[n].header["ranks"], P);
      EXPECT_FALSE(answers[n].header.contains("answered_by"));  // the handler never saw it
      EXPECT_TRUE(answers[n].payload.empty());
    }
    EXPECT_EQ(answers[0].header["id"], 7);
    EXPECT_EQ(answers[1].header["id"], "s");
    EXPECT_EQ(answers[2].header["id"], "p");
    EXPECT_EQ(answers[3].header["id"], "z");
    if (with_wake) {
      EXPECT_EQ(pool.board.raised, 2);  // the pings woke nobody
    }
  });
}

TEST(PoolLoop, RefusedRequestsGetErrorRepliesAndServingGoesOn) {
  for_every_pool([](int P, bool with_wake) {
    PoolRun pool(P, with_wake);
    pool.clients.send("c", std::string("{not json"));
    pool.clients.send("c", load("u", "no_such_volume"));
    pool.clients.send("c", request("status", "s"));
    pool.clients.send("c", request("teleport", "t"));
    pool.clients.send("c", load("w", "../cthead"));
    pool.clients.send("c", request("shutdown", "z"));
    pool.start();
    pool.join();
    for (int r = 0; r < P; ++r) EXPECT_EQ(pool.log.of(r), (std::vector<std::string>{"s", "z"})) << "rank " << r;
    const auto answers = pool.clients.answers();
    ASSERT_EQ(answers.size(), 6u);
    struct Refusal {
      size_t answer;             // index in the replies
      nlohmann::json id;         // echoed id (null when the header does not parse)
      const char* code;          // error code
      nlohmann::json field;      // offending field (null: the header as a whole)
    };
    for (const Refusal& e : {Refusal{0, nullptr, "invalid_request", nullptr}, Refusal{1, "u", "not_found", "dataset"},
                             Refusal{3, "t", "invalid_request", "type"}, Refusal{4, "w", "invalid_request", "dataset"}}) {
      const nlohmann::json& h = answers[e.answer].header;
      SCOPED_TRACE(h.dump());
      EXPECT_EQ(h["ok"], false);
      EXPECT_EQ(h["id"], e.id);
      EXPECT_EQ(h["error"]["code"], e.code);
      EXPECT_EQ(h["error"]["field"], e.field);
    }
    EXPECT_EQ(answers[2].header["id"], "s");
    EXPECT_EQ(answers[2].header["ok"], true);
    EXPECT_EQ(answers[5].header["id"], "z");
    if (with_wake) {
      EXPECT_EQ(pool.board.raised, 2);  // refusals woke nobody
    }
  });
}

TEST(PoolLoop, ShutdownStopsEveryRank) {
  for_every_pool([](int P, bool with_wake) {
    PoolRun pool(P, with_wake);
    pool.clients.send("c", request("shutdown", "z"));
    pool.clients.send("c", request("status", "after"));
    pool.start();
    pool.join();  // returns only when every rank has left the loop
    for (int r = 0; r < P; ++r) EXPECT_EQ(pool.log.of(r), (std::vector<std::string>{"z"})) << "rank " << r;
    const auto answers = pool.clients.answers();
    ASSERT_EQ(answers.size(), 1u);
    EXPECT_EQ(answers[0].header["type"], "shutdown");
    EXPECT_EQ(pool.clients.unread(), 1u);  // the request after shutdown was never read
  });
}

nlohmann::json render(const std::string& id) {
  nlohmann::json r = request("render", id);
  r["dataset"] = "cthead";
  return r;
}

// Sends `n` renders that may go alone (ids alone-0 ...) and a shutdown (id z), each from its own client, runs
// the pool to its end and returns the ids in the order sent.
std::vector<std::string> serve_alone_renders(PoolRun& pool, int n) {
  std::vector<std::string> ids;
  for (int k = 0; k < n; ++k) ids.push_back("alone-" + std::to_string(k));
  ids.push_back("z");
  for (const std::string& id : ids) pool.clients.send("client-" + id, id == "z" ? request("shutdown", id) : render(id));
  pool.start();
  pool.join();
  return ids;
}

TEST(PoolLoop, WaitingRendersGoOnePerRankInArrivalOrder) {
  for_every_pool([](int P, bool with_wake) {
    PoolRun pool(P, with_wake);
    pool.batches = true;
    // Five that may go alone, one that may not (it breaks the run), two more, shutdown.
    const std::vector<std::string> ids = {"alone-0", "alone-1", "alone-2", "alone-3", "alone-4",
                                          "together", "alone-5", "alone-6", "z"};
    for (const std::string& id : ids) pool.clients.send("client-" + id, id == "z" ? request("shutdown", id) : render(id));
    pool.start();  // everything is waiting before rank 0 looks
    pool.join();
    const auto answers = pool.clients.answers();
    ASSERT_EQ(answers.size(), ids.size());
    for (size_t n = 0; n < ids.size(); ++n) {
      EXPECT_EQ(answers[n].header["id"], ids[n]);  // arrival order, batched or not
      EXPECT_EQ(answers[n].client, "client-" + ids[n]);
      EXPECT_EQ(std::string(answers[n].payload.begin(), answers[n].payload.end()), ids[n]);
    }
    // The batches rank 0 forms: at most P at a time from what has arrived, never fewer than two.
    std::vector<std::vector<std::string>> expect_alone(P);  // per rank: "id/batch size"
    std::vector<std::string> expect_together;               // every rank handles these
    std::vector<int> by(ids.size(), 0);                     // which rank answers each request
    auto batch_up = [&](size_t first, size_t end) {
      for (size_t b = first; b < end;) {
        const size_t n = std::min<size_t>(P, end - b);
        if (n < 2) {
          expect_together.push_back(ids[b++]);
          continue;
        }
        for (size_t q = 0; q < n; ++q, ++b) {
          expect_alone[q].push_back(ids[b] + "/" + std::to_string(n));
          by[b] = static_cast<int>(q);
        }
      }
    };
    batch_up(0, 5);
    expect_together.push_back("together");
    batch_up(6, 8);
    expect_together.push_back("z");
    for (int r = 0; r < P; ++r) {
      EXPECT_EQ(pool.alone_log.of(r), expect_alone[r]) << "rank " << r;
      EXPECT_EQ(pool.log.of(r), expect_together) << "rank " << r;
    }
    for (size_t n = 0; n < ids.size(); ++n) EXPECT_EQ(answers[n].header["answered_by"], by[n]) << ids[n];
  });
}

TEST(PoolLoop, BatchRoundsGiveEachRankSeveralFramesInWholeRounds) {
  for_every_pool([](int P, bool with_wake) {
    if (P < 2) return;  // a pool of one never batches
    PoolRun pool(P, with_wake);
    pool.batches = true;
    pool.batch_rounds = 2;
    // 2P + P + 1 renders that may go alone, then shutdown: a batch of 2P (two rounds), then P + 1 waiting, of
    // which one whole round goes (P), then the last one alone goes with every rank.
    const std::vector<std::string> ids = serve_alone_renders(pool, 3 * P + 1);
    const auto answers = pool.clients.answers();
    ASSERT_EQ(answers.size(), ids.size());
    for (size_t n = 0; n < ids.size(); ++n) EXPECT_EQ(answers[n].header["id"], ids[n]);  // arrival order
    for (int q = 0; q < P; ++q) {
      // Rounds of P: rank q renders q and P + q of the first batch, 2P + q of the second.
      const std::vector<std::string> expect = {ids[q] + "/" + std::to_string(P), ids[P + q] + "/" + std::to_string(P),
                                               ids[2 * P + q] + "/" + std::to_string(P)};
      EXPECT_EQ(pool.alone_log.of(q), expect) << "rank " << q;
      EXPECT_EQ(pool.log.of(q), (std::vector<std::string>{ids[3 * P], "z"})) << "rank " << q;
    }
    for (size_t n = 0; n < 3 * static_cast<size_t>(P); ++n) EXPECT_EQ(answers[n].header["answered_by"], int(n % P));
  });
}

TEST(PoolLoop, BatchRoundsSendEachFrameOnWhileTheOthersRender) {
  // Rank 1's second frame of a two-round batch waits for the first round's answers: they must go out while it
  // renders (rank 1 sends its first frame on without waiting, rank 0 answers it between its own frames), not at
  // the batch's end.
  PoolRun pool(2, true);
  pool.batches = true;
  pool.batch_rounds = 2;
  std::atomic<bool> seen_first_round{false};
  pool.before_alone = [&](int rank, const std::string& id) {
    if (rank == 1 && id == "alone-3") seen_first_round = pool.clients.wait_for_answers(2).size() >= 2;
  };
  const std::vector<std::string> ids = {"alone-0", "alone-1", "alone-2", "alone-3", "z"};
  for (const std::string& id : ids) pool.clients.send("client-" + id, id == "z" ? request("shutdown", id) : render(id));
  pool.start();
  pool.join();
  EXPECT_TRUE(seen_first_round);
  const auto answers = pool.clients.answers();
  ASSERT_EQ(answers.size(), ids.size());
  for (size_t n = 0; n < ids.size(); ++n) EXPECT_EQ(answers[n].header["id"], ids[n]);
  EXPECT_EQ(pool.alone_log.of(1), (std::vector<std::string>{"alone-1/2", "alone-3/2"}));
}

TEST(PoolLoop, ClaimedFramesGoToTheRankThatIsFreeAndAreAnsweredInOrder) {
  // Rank 0 is slowed down (20 ms a frame, as when other work shares its core); the others take the batch's next
  // frame as they come free, so they render more of it. A batch of 4P (batch_rounds 4) starts; the render waiting
  // behind it is added while it runs, and the shutdown behind that (which may not go alone) closes it. Every frame
  // is rendered once, every rank notes the start's frames and then the added one alike, the answers keep arrival
  // order and say who rendered them.
  for_every_pool([](int P, bool with_wake) {
    if (P < 2) return;  // a pool of one never batches
    PoolRun pool(P, with_wake);
    pool.batches = pool.claims = true;
    pool.batch_rounds = 4;
    pool.before_alone = [](int rank, const std::string&) {
      std::this_thread::sleep_for(rank == 0 ? std::chrono::milliseconds(20) : std::chrono::milliseconds(1));
    };
    const int frames = 4 * P + 1;
    const std::vector<std::string> ids = serve_alone_renders(pool, frames);
    const auto answers = pool.clients.answers();
    ASSERT_EQ(answers.size(), ids.size());
    std::vector<int> rendered(P, 0);
    std::multiset<std::string> all;
    std::string start;
    for (int n = 0; n < 4 * P; ++n) start += (n ? "," : "") + ids[n];
    for (int q = 0; q < P; ++q) {
      for (const std::string& f : pool.alone_log.of(q)) all.insert(f);
      rendered[q] = static_cast<int>(pool.alone_log.of(q).size());
      EXPECT_EQ(pool.noted_log.of(q), (std::vector<std::string>{start, ids[4 * P]})) << "rank " << q;
      EXPECT_EQ(pool.log.of(q), (std::vector<std::string>{"z"})) << "rank " << q;  // nothing else with every rank
    }
    EXPECT_EQ(all, std::multiset<std::string>(ids.begin(), ids.end() - 1));  // each frame once, the added one too
    for (size_t n = 0; n < ids.size(); ++n) {
      EXPECT_EQ(answers[n].header["id"], ids[n]);  // arrival order
      EXPECT_EQ(std::string(answers[n].payload.begin(), answers[n].payload.end()), ids[n]);
    }
    // The fixed share would give rank 0 four frames; at 20 against 1 ms a frame it takes one or two.
    EXPECT_LE(rendered[0], 2) << "rank 0 rendered " << rendered[0] << " of " << frames;
    for (size_t n = 0; n + 1 < ids.size(); ++n) {
      const int by = answers[n].header["answered_by"];
      const auto& log = pool.alone_log.of(by);
      EXPECT_NE(std::find(log.begin(), log.end(), ids[n]), log.end()) << ids[n];
    }
  });
}

TEST(PoolLoop, ClaimedBatchTakesRendersThatArriveWhileItRuns) {
  // Renders sent while a batch runs (here: once rank 1 has rendered its first frame) join it: rank 1 goes on to
  // them without a broadcast in between, and only the shutdown is handled by every rank together.
  PoolRun pool(2, true);
  pool.batches = pool.claims = true;
  pool.batch_rounds = 1;  // the batch starts with 2 frames
  std::atomic<bool> sent{false};
  pool.before_alone = [&](int rank, const std::string& id) {
    if (rank == 0) std::this_thread::sleep_for(std::chrono::milliseconds(30));  // rank 0's core is busy elsewhere
    if (rank == 1 && !sent.exchange(true))
      for (int n = 2; n < 6; ++n) pool.clients.send("client-" + std::to_string(n), render("alone-" + std::to_string(n)));
    (void)id;
  };
  pool.clients.send("client-0", render("alone-0"));
  pool.clients.send("client-1", render("alone-1"));
  pool.start();
  const auto six = pool.clients.wait_for_answers(6);
  pool.clients.send("client-z", request("shutdown", "z"));
  pool.join();
  ASSERT_EQ(six.size(), 6u);
  for (int n = 0; n < 6; ++n) EXPECT_EQ(six[n].header["id"], "alone-" + std::to_string(n));
  const auto noted = pool.noted_log.of(1);
  ASSERT_FALSE(noted.empty());
  EXPECT_EQ(noted[0], "alone-0,alone-1");
  EXPECT_GE(noted.size(), 2u) << "nothing was added to the running batch";
  EXPECT_GE(pool.alone_log.of(1).size(), 3u) << "rank 1 did not go on to the renders that arrived";
  EXPECT_EQ(pool.log.of(1), (std::vector<std::string>{"z"}));
  EXPECT_EQ(pool.noted_log.of(0), noted);
  EXPECT_EQ(pool.board.broadcasts, 2) << "the renders that arrived went in a batch of their own";  // batch, shutdown
}

TEST(PoolLoop, IdleRanksSleepUntilARequestArrives) {
  constexpr auto kIdle = 300ms;         // how long the pool sits without requests
  constexpr double kIdleCpuLimit = 0.05;  // CPU seconds a rank may use meanwhile (spinning would use ~0.3)
  for_every_pool([&](int P, bool with_wake) {
    PoolRun pool(P, with_wake);
    pool.start();
    std::this_thread::sleep_for(kIdle);
    for (int r = 0; r < P; ++r) EXPECT_TRUE(pool.log.of(r).empty()) << "rank " << r << " ran before any request";
    pool.clients.send("c", request("status", "first"));
    const auto answers = pool.clients.wait_for_answers(1);
    ASSERT_EQ(answers.size(), 1u);
    EXPECT_EQ(answers[0].header["id"], "first");
    pool.log.wait_until_each_handled(1);
    for (int r = 0; r < P; ++r) {
      EXPECT_EQ(pool.log.of(r), (std::vector<std::string>{"first"})) << "rank " << r;
      EXPECT_GE(pool.idle_cpu[r], 0.0) << "rank " << r;
      EXPECT_LT(pool.idle_cpu[r], kIdleCpuLimit) << "rank " << r << " used CPU while idle";
    }
    pool.clients.send("c", request("shutdown", "z"));
    pool.join();
    EXPECT_EQ(pool.clients.answers().size(), 2u);
  });
}

// swpool's socket thread wakes the other ranks as each request arrives, before rank 0 has
// screened it. A request rank 0 then answers alone (refused, or a ping) must not leave them
// awake in the broadcast (under MPI: spinning on a core until the next request): rank 0
// takes the wake-up back with an empty batch, which no handler sees.
TEST(PoolLoop, AnEarlyWakeUpForARequestRankZeroAnswersAloneIsTakenBack) {
  for (int P : {2, 3, 4}) {
    SCOPED_TRACE("P=" + std::to_string(P));
    PoolRun pool(P, true);
    pool.clients.on_arrival = [&] { pool.board.wake_early(); };
    pool.start();
    const std::vector<std::string> sent = {"{not json", request("status", "s").dump(), request("teleport", "t").dump(),
                                           request("ping", "p").dump(), request("shutdown", "z").dump()};
    for (size_t n = 0; n < sent.size(); ++n) {  // one at a time: every early wake-up meets an idle pool
      pool.clients.send("c", sent[n]);
      ASSERT_EQ(pool.clients.wait_for_answers(n + 1).size(), n + 1);
      if (n + 1 < sent.size()) std::this_thread::sleep_for(20ms);  // the others back asleep before the next
    }
    pool.join();
    for (int r = 0; r < P; ++r) EXPECT_EQ(pool.log.of(r), (std::vector<std::string>{"s", "z"})) << "rank " << r;
    const auto answers = pool.clients.answers();
    ASSERT_EQ(answers.size(), 5u);
    EXPECT_EQ(answers[0].header["ok"], false);
    EXPECT_EQ(answers[1].header["id"], "s");
    EXPECT_EQ(answers[2].header["error"]["field"], "type");
    EXPECT_EQ(answers[3].header["type"], "ping");
    EXPECT_EQ(answers[4].header["id"], "z");
    EXPECT_EQ(pool.board.raised, 5) << "one wake-up per request, each raised early, none raised twice";
    EXPECT_EQ(pool.board.broadcasts, 5) << "two served, three taken back by empty batches";
    for (int r = 1; r < P; ++r) EXPECT_EQ(pool.board.consumed[r], 5) << "rank " << r << " left a wake-up untaken";
  }
}

TEST(PoolLoop, EarlyWakeUpsOfQueuedRequestsAreTakenOncePerBroadcast) {
  for (int P : {2, 4}) {
    SCOPED_TRACE("P=" + std::to_string(P));
    PoolRun pool(P, true);
    pool.clients.on_arrival = [&] { pool.board.wake_early(); };
    const std::vector<std::string> ids = {"a", "b", "c", "z"};
    for (const char* id : {"a", "b", "c"}) pool.clients.send("c", request("status", id));
    pool.clients.send("c", std::string("{not json"));
    pool.clients.send("c", request("shutdown", "z"));
    pool.start();  // all queued: the first arrival's early wake-up stands for the first broadcast
    pool.join();
    for (int r = 0; r < P; ++r) EXPECT_EQ(pool.log.of(r), ids) << "rank " << r;
    ASSERT_EQ(pool.clients.answers().size(), 5u);
    EXPECT_EQ(pool.board.broadcasts, 4);
    EXPECT_EQ(pool.board.raised, 4) << "the early wake-up served a broadcast; the others raised their own";
    for (int r = 1; r < P; ++r) EXPECT_EQ(pool.board.consumed[r], 4) << "rank " << r;
  }
}

}  // namespace
}  // namespace sw
