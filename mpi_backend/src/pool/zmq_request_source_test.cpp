// zmq_request_source_test.cpp: rank 0's client socket over a real ZeroMQ ROUTER (inproc): the early wake-up
// reaches the other ranks only for a request the main thread waits for; pings are answered on the socket thread;
// replies come back in the order they were sent. (Binary swpool_tests: ZeroMQ stays out of swcore_tests.)
#include "pool/zmq_request_source.h"

#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <string>
#include <thread>
#include <vector>

#include <nlohmann/json.hpp>
#include <zmq_addon.hpp>

namespace sw {
namespace {

using namespace std::chrono_literals;

constexpr auto kPatience = 10s;  // longest wait for anything before a test fails instead of hanging

// CountingWake Definition: counts the socket thread's early wake-ups (the serve loop's wake()/wait() unused).
class CountingWake final : public WakeSignal {
 public:
  void wake() override {}
  void wait() override {}
  void wake_early() override { early.fetch_add(1); }
  std::atomic<int> early{0};  // wake_early calls so far
};

std::atomic<int> endpoint_count{0};

// SourceAndClient Definition: a source on an inproc endpoint of its own and a DEALER client connected to it.
struct SourceAndClient {
  zmq::context_t context{1};
  CountingWake wake;
  std::string endpoint = "inproc://zmq-request-source-test-" + std::to_string(endpoint_count++);
  ZmqRequestSource source{context, endpoint, 2, std::nullopt, &wake};
  zmq::socket_t client{context, zmq::socket_type::dealer};
  SourceAndClient() {
    client.set(zmq::sockopt::linger, 0);
    client.set(zmq::sockopt::rcvtimeo, 10000);
    client.connect(endpoint);
  }
  void send(const std::string& header) {
    client.send(zmq::message_t(), zmq::send_flags::sndmore);  // the DEALER's empty delimiter
    client.send(zmq::buffer(header), zmq::send_flags::none);
  }
  // The next reply's header (after the delimiter); fails the test after kPatience.
  nlohmann::json answer() {
    std::vector<zmq::message_t> frames;
    if (!zmq::recv_multipart(client, std::back_inserter(frames))) {
      ADD_FAILURE() << "no reply within the client's receive timeout";
      return nullptr;
    }
    EXPECT_GE(frames.size(), 2u);
    return frames.size() >= 2 ? nlohmann::json::parse(frames[1].to_string()) : nlohmann::json(nullptr);
  }
  // try_receive until a request has come through (the socket thread hands it over on its own time).
  bool take(std::string& header, Envelope& from) {
    const auto until = std::chrono::steady_clock::now() + kPatience;
    while (std::chrono::steady_clock::now() < until) {
      if (source.try_receive(header, from)) return true;
      std::this_thread::sleep_for(1ms);
    }
    return false;
  }
};

std::string render_header(const std::string& id) { return nlohmann::json{{"v", 1}, {"type", "render"}, {"id", id}}.dump(); }

// A request that arrives while the main thread is busy elsewhere (rendering, answering) must not ready the
// other ranks: they would spin until the main thread comes round to it. One that arrives while the main thread
// waits in receive() readies them, before the main thread has it.
TEST(ZmqRequestSource, WakesTheOtherRanksEarlyOnlyForARequestTheMainThreadWaitsFor) {
  SourceAndClient t;
  EXPECT_FALSE(t.source.waiting_in_receive());
  t.send(render_header("busy"));
  std::string header;
  Envelope from;
  ASSERT_TRUE(t.take(header, from));
  EXPECT_EQ(nlohmann::json::parse(header)["id"], "busy");
  EXPECT_EQ(t.wake.early.load(), 0) << "a request the main thread did not wait for raised the early wake-up";

  std::atomic<bool> sent{false};
  std::thread client([&] {  // sends once the main thread is blocked in receive()
    const auto until = std::chrono::steady_clock::now() + kPatience;
    while (!t.source.waiting_in_receive() && std::chrono::steady_clock::now() < until) std::this_thread::sleep_for(1ms);
    t.send(render_header("waited"));
    sent = true;
  });
  t.source.receive(header, from);
  client.join();
  ASSERT_TRUE(sent.load());
  EXPECT_EQ(nlohmann::json::parse(header)["id"], "waited");
  EXPECT_EQ(t.wake.early.load(), 1) << "the request the main thread waited for did not raise the early wake-up";
  EXPECT_FALSE(t.source.waiting_in_receive());
}

// Pings never reach the main thread and wake no rank; the main thread's replies come back in order.
TEST(ZmqRequestSource, AnswersPingsItselfAndRepliesInOrder) {
  SourceAndClient t;
  t.send(nlohmann::json{{"v", 1}, {"type", "ping"}, {"id", "p"}}.dump());
  nlohmann::json pong = t.answer();
  EXPECT_EQ(pong["type"], "ping");
  EXPECT_EQ(pong["ranks"], 2);
  EXPECT_EQ(t.wake.early.load(), 0);
  std::vector<Envelope> from(3);
  std::string header;
  for (int n = 0; n < 3; ++n) t.send(render_header("r" + std::to_string(n)));
  for (int n = 0; n < 3; ++n) {
    ASSERT_TRUE(t.take(header, from[n]));
    EXPECT_EQ(nlohmann::json::parse(header)["id"], "r" + std::to_string(n));
  }
  for (int n = 0; n < 3; ++n)
    t.source.reply(from[n], {{"id", "r" + std::to_string(n)}, {"ok", true}}, std::vector<unsigned char>(16, uint8_t(n)));
  for (int n = 0; n < 3; ++n) EXPECT_EQ(t.answer()["id"], "r" + std::to_string(n));
}

}  // namespace
}  // namespace sw
