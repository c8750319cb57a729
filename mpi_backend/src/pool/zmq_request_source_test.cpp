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

// Direct mode (a ping endpoint): the main thread owns the clients' socket; the socket thread serves the ping
// endpoint alone.
struct DirectSourceAndClients {
  zmq::context_t context{1};
  CountingWake wake;
  std::string endpoint = "inproc://zmq-request-source-direct-" + std::to_string(endpoint_count++);
  std::string ping_endpoint = endpoint + "-ping";
  ZmqRequestSource source{context, endpoint, 2, std::nullopt, &wake, nullptr, ping_endpoint};
  zmq::socket_t client{context, zmq::socket_type::dealer};
  zmq::socket_t heartbeat{context, zmq::socket_type::dealer};
  DirectSourceAndClients() {
    for (zmq::socket_t* s : {&client, &heartbeat}) {
      s->set(zmq::sockopt::linger, 0);
      s->set(zmq::sockopt::rcvtimeo, 10000);
    }
    client.connect(endpoint);
    heartbeat.connect(ping_endpoint);
  }
  static void send(zmq::socket_t& s, const std::string& header) {
    s.send(zmq::message_t(), zmq::send_flags::sndmore);
    s.send(zmq::buffer(header), zmq::send_flags::none);
  }
  static nlohmann::json answer(zmq::socket_t& s, size_t* frame_count = nullptr) {
    std::vector<zmq::message_t> frames;
    if (!zmq::recv_multipart(s, std::back_inserter(frames))) {
      ADD_FAILURE() << "no reply within the client's receive timeout";
      return nullptr;
    }
    if (frame_count) *frame_count = frames.size();
    // A request without a delimiter is answered without one: the header is then the only frame.
    const size_t at = frames.size() >= 2 && frames[0].size() == 0 ? 1 : 0;
    return nlohmann::json::parse(frames[at].to_string());
  }
};

std::string ping_header(const std::string& id) { return nlohmann::json{{"v", 1}, {"type", "ping"}, {"id", id}}.dump(); }

// The heartbeat's pings are answered while the main thread is busy (it never calls receive here), requests
// wait for the main thread in order, and the ping endpoint refuses anything but a ping.
TEST(ZmqRequestSourceDirect, PingEndpointAnswersWhileTheMainThreadIsBusy) {
  DirectSourceAndClients t;
  for (int n = 0; n < 3; ++n) t.send(t.client, render_header("r" + std::to_string(n)));
  t.send(t.heartbeat, ping_header("hb"));
  nlohmann::json pong = t.answer(t.heartbeat);
  EXPECT_EQ(pong["id"], "hb");
  EXPECT_EQ(pong["type"], "ping");
  EXPECT_EQ(pong["ranks"], 2);
  t.send(t.heartbeat, render_header("wrong-door"));
  nlohmann::json refused = t.answer(t.heartbeat);
  EXPECT_EQ(refused["id"], "wrong-door");
  EXPECT_EQ(refused["ok"], false);
  EXPECT_EQ(refused["error"]["code"], "invalid_request");
  std::string header;
  std::vector<Envelope> from(3);
  for (int n = 0; n < 3; ++n) {
    t.source.receive(header, from[n]);
    EXPECT_EQ(nlohmann::json::parse(header)["id"], "r" + std::to_string(n));
  }
  EXPECT_EQ(t.wake.early.load(), 0) << "requests queued before receive() raised the early wake-up";
  for (int n = 0; n < 3; ++n)
    t.source.reply(from[n], {{"id", "r" + std::to_string(n)}, {"ok", true}}, std::vector<unsigned char>(16, uint8_t(n)));
  for (int n = 0; n < 3; ++n) {
    size_t frames = 0;
    EXPECT_EQ(t.answer(t.client, &frames)["id"], "r" + std::to_string(n));
    EXPECT_EQ(frames, 3u) << "delimiter, header, image";
  }
  EXPECT_FALSE(t.source.try_receive(header, from[0]));
}

// On the clients' endpoint the main thread answers a ping and a malformed request itself, in turn, and hands
// on the next request; only a request it waited for raises the early wake-up (not the ping before it).
TEST(ZmqRequestSourceDirect, MainThreadAnswersPingsAndRefusalsInTurn) {
  DirectSourceAndClients t;
  std::atomic<bool> sent{false};
  std::thread client([&] {
    const auto until = std::chrono::steady_clock::now() + kPatience;
    while (!t.source.waiting_in_receive() && std::chrono::steady_clock::now() < until) std::this_thread::sleep_for(1ms);
    t.send(t.client, ping_header("p"));
    t.client.send(zmq::buffer(std::string("no delimiter")), zmq::send_flags::none);
    std::this_thread::sleep_for(20ms);  // the main thread blocks again before the request
    t.send(t.client, render_header("waited"));
    sent = true;
  });
  std::string header;
  Envelope from;
  t.source.receive(header, from);
  client.join();
  ASSERT_TRUE(sent.load());
  EXPECT_EQ(nlohmann::json::parse(header)["id"], "waited");
  nlohmann::json pong = t.answer(t.client);
  EXPECT_EQ(pong["id"], "p");
  EXPECT_EQ(pong["ranks"], 2);
  EXPECT_EQ(t.answer(t.client)["ok"], false) << "the framing error is answered, not dropped";
  EXPECT_EQ(t.wake.early.load(), 1) << "only the request waited for wakes the other ranks early";
}

}  // namespace
}  // namespace sw
