// piece_crop_test.cpp: a partial image cropped to the bounding box of its non-zero pixels combines
// exactly as the whole window does (composite/pieces.h), for every way a piece joins an image:
// the bytes a rank leaves out of a piece change no pixel (results/leave_out.md).
#include "composite/pieces.h"

#include <gtest/gtest.h>

#include <cstring>
#include <vector>

namespace sw {
namespace {

// A window with a few premultiplied pixels inside a zero border (and zero holes).
IntermediateImage partial(int C) {
  IntermediateImage img;
  img.reset(5, 3, 40, 30, C);
  for (int v = 8; v < 21; ++v)
    for (int u = 11; u < 33; ++u) {
      if ((u * 7 + v * 3) % 5 == 0) continue;  // holes inside the box stay zero
      float* px = img.row(v) + size_t(u) * C;
      const float a = 0.05f + 0.9f * float((u * 13 + v * 29) % 17) / 17;
      for (int c = 0; c + 1 < C; ++c) px[c] = a * float((u + c * v) % 11) / 11;
      px[C - 1] = a;
    }
  return img;
}

// The image the piece lands in: other content everywhere, so `under` and `over` both do work.
IntermediateImage accumulator(int C) {
  IntermediateImage img;
  img.reset(0, 0, 60, 45, C);
  for (size_t n = 0; n < img.pixels.size(); n += C) {
    const float a = float((n / C) % 7) / 7;
    for (int c = 0; c + 1 < C; ++c) img.pixels[n + c] = a * 0.5f;
    img.pixels[n + C - 1] = a;
  }
  return img;
}

TEST(PieceCrop, CroppedPieceCombinesExactlyAsTheWholeWindow) {
  for (int C : {2, 4}) {
    const IntermediateImage p = partial(C);
    const Rect whole = window_rect(p);
    const Rect box = nonzero_rect(p, whole);
    EXPECT_EQ(box.x0, 5 + 11);
    EXPECT_EQ(box.y0, 3 + 8);
    EXPECT_LT(size_t(box.width()) * box.height(), size_t(whole.width()) * whole.height() / 2);
    for (Blend mode : {Blend::under, Blend::over, Blend::max, Blend::add}) {
      IntermediateImage a = accumulator(C), b = accumulator(C);
      std::vector<float> row;
      blend_piece(a, view_of(p, whole), mode, row);
      blend_piece(b, view_of(p, box), mode, row);
      EXPECT_EQ(std::memcmp(a.pixels.data(), b.pixels.data(), a.pixels.size() * sizeof(float)), 0)
          << "C=" << C << " mode=" << int(mode);
      EXPECT_NE(std::memcmp(a.pixels.data(), accumulator(C).pixels.data(), a.pixels.size() * sizeof(float)), 0);
    }
    // On the wire: the cropped piece is smaller and reads back to the same rectangle.
    std::vector<uint8_t> full_bytes, crop_bytes;
    append_piece(full_bytes, p, whole);
    append_piece(crop_bytes, p, box);
    EXPECT_EQ(full_bytes.size(), sizeof(PieceHeader) + size_t(whole.width()) * whole.height() * C * sizeof(float));
    EXPECT_EQ(crop_bytes.size(), sizeof(PieceHeader) + size_t(box.width()) * box.height() * C * sizeof(float));
    PieceView v;
    EXPECT_EQ(read_piece(crop_bytes.data(), crop_bytes.size(), &v), crop_bytes.size());
    EXPECT_EQ(v.rect.x0, box.x0);
    EXPECT_EQ(v.rect.y1, box.y1);
  }
}

TEST(PieceCrop, AnAllZeroPartialHasAnEmptyBox) {
  IntermediateImage p;
  p.reset(2, 2, 16, 16, 4);
  EXPECT_TRUE(nonzero_rect(p, window_rect(p)).empty());  // such a rank sends no piece at all
}

}  // namespace
}  // namespace sw
