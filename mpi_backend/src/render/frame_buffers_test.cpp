// frame_buffers_test.cpp: a given-back buffer is taken again, bytes kept; small ones never crowd out big ones.
#include "render/frame_buffers.h"

#include <gtest/gtest.h>

namespace sw {
namespace {

// Sizes no other test's frame has, so the free list's other buffers cannot answer.
constexpr size_t kBig = (64u << 20) + 12;

TEST(FrameBuffers, AGivenBackBufferIsTakenAgainWithItsBytes) {
  std::vector<uint8_t> a = take_frame_buffer(kBig);
  ASSERT_EQ(a.size(), kBig);
  a[0] = 7;
  a[kBig - 1] = 9;
  const uint8_t* where = a.data();
  give_back_frame_buffer(std::move(a));
  std::vector<uint8_t> b = take_frame_buffer(kBig);
  EXPECT_EQ(b.data(), where);
  EXPECT_EQ(b[0], 7);  // not cleared: a frame overwrites every byte itself
  EXPECT_EQ(b[kBig - 1], 9);
  give_back_frame_buffer(std::move(b));
}

TEST(FrameBuffers, SmallBuffersDoNotCrowdOutABigOne) {
  std::vector<uint8_t> big = take_frame_buffer(kBig + 1);
  const uint8_t* where = big.data();
  give_back_frame_buffer(std::move(big));
  for (int n = 0; n < 10; ++n) give_back_frame_buffer(std::vector<uint8_t>(100));  // encoded frames coming back
  std::vector<uint8_t> again = take_frame_buffer(kBig + 1);
  EXPECT_EQ(again.data(), where);
}

TEST(FrameBuffers, ATakeBiggerThanAnyKeptBufferAllocatesTheWholeSize) {
  std::vector<uint8_t> a = take_frame_buffer(kBig * 2);
  EXPECT_EQ(a.size(), kBig * 2);
}

}  // namespace
}  // namespace sw
