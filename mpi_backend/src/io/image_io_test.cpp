// image_io_test.cpp: the frame encoders round-trip. PNG (every filter and level of our writer, libspng,
// encode_image) decodes to to_rgba8 bit for bit; WebP lossless likewise; JPEG decodes within a measured
// PSNR of the image over black and alpha is dropped; lossy WebP keeps alpha exactly.
#include "io/image_io.h"

#include <gtest/gtest.h>
#include <spng.h>
#include <turbojpeg.h>
#include <webp/decode.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <memory>
#include <random>
#include <string>
#include <utility>

#include "io/image_encoders.h"
#include "render/renderer.h"
#include "transfer/transfer_function.h"
#include "io/volume_io.h"
#include "test_paths.h"

namespace sw {
namespace {

// Test Images: premultiplied float RGBA as the renderer makes it.
struct Named {
  std::string name;
  Image img;
};

// Colour c (straight) at alpha a, premultiplied.
void set(Image& img, int x, int y, float r, float g, float b, float a) {
  float* p = img.pixel(x, y);
  p[0] = r * a, p[1] = g * a, p[2] = b * a, p[3] = a;
}

Image gradient(int w, int h) {
  Image img(w, h);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x)
      set(img, x, y, float(x) / std::max(1, w - 1), float(y) / std::max(1, h - 1), 0.5f,
          0.25f + 0.75f * float(x + y) / std::max(1, w + h - 2));
  return img;
}

Image noise(int w, int h, unsigned seed) {
  Image img(w, h);
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(0.0f, 1.0f);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) set(img, x, y, u(rng), u(rng), u(rng), u(rng));
  return img;
}

// A soft disc on a fully transparent background, with faint alpha (rounding to 0 while the
// straight colour is not 0) around its rim.
Image disc(int w, int h) {
  Image img(w, h);
  const float cx = w * 0.5f, cy = h * 0.45f, rad = std::min(w, h) * 0.35f;
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      const float d = std::hypot(x + 0.5f - cx, y + 0.5f - cy) / rad;
      const float a = d < 1 ? 1.0f - d * d : d < 1.1f ? 0.0015f : 0.0f;
      set(img, x, y, 0.9f, 0.6f * (1 - d * 0.3f), 0.3f, a);
    }
  return img;
}

// A CThead frame (ct-bone), transparent around the skull: the images the pool serves.
const Image& cthead_frame() {
  static const Image img = [] {
    auto vol = std::make_shared<const Volume>(load_volume(test::bundled_dataset()));
    Renderer r(vol);
    r.set_transfer_function(preset("ct-bone"));
    View v;
    v.azimuth = 30;
    v.elevation = 20;
    v.width = 133;
    v.height = 96;
    return r.render(v, RenderOptions{});
  }();
  return img;
}

std::vector<Named> images() {
  return {{"gradient 64x48", gradient(64, 48)}, {"gradient 257x3", gradient(257, 3)},
          {"noise 31x17", noise(31, 17, 1)},    {"noise 1x1", noise(1, 1, 2)},
          {"disc 101x77", disc(101, 77)},       {"transparent 5x4", Image(5, 4)},
          {"1x1 opaque", gradient(1, 1)},       {"cthead 133x96", cthead_frame()}};
}

// Decoders
std::vector<uint8_t> decode_png(const std::vector<unsigned char>& png, int* w, int* h) {
  struct Free {
    void operator()(spng_ctx* c) const { spng_ctx_free(c); }
  };
  std::unique_ptr<spng_ctx, Free> ctx(spng_ctx_new(0));
  EXPECT_EQ(spng_set_png_buffer(ctx.get(), png.data(), png.size()), 0);
  spng_ihdr ihdr{};
  EXPECT_EQ(spng_get_ihdr(ctx.get(), &ihdr), 0);
  EXPECT_EQ(ihdr.bit_depth, 8);
  EXPECT_EQ(ihdr.color_type, SPNG_COLOR_TYPE_TRUECOLOR_ALPHA);
  *w = static_cast<int>(ihdr.width), *h = static_cast<int>(ihdr.height);
  size_t size = 0;
  EXPECT_EQ(spng_decoded_image_size(ctx.get(), SPNG_FMT_RGBA8, &size), 0);
  std::vector<uint8_t> out(size);
  // SPNG_DECODE_USE_... none: no gamma, no transparency tricks; CRCs are checked by default.
  const int err = spng_decode_image(ctx.get(), out.data(), out.size(), SPNG_FMT_RGBA8, 0);
  EXPECT_EQ(err, 0) << spng_strerror(err);
  return out;
}

std::vector<uint8_t> decode_jpeg_rgb(const std::vector<unsigned char>& jpg, int* w, int* h, int* subsamp) {
  tjhandle d = tjInitDecompress();
  int cs = 0;
  EXPECT_EQ(tjDecompressHeader3(d, jpg.data(), jpg.size(), w, h, subsamp, &cs), 0);
  std::vector<uint8_t> out(size_t(*w) * *h * 3);
  EXPECT_EQ(tjDecompress2(d, jpg.data(), jpg.size(), out.data(), *w, 0, *h, TJPF_RGB, 0), 0) << tjGetErrorStr2(d);
  tjDestroy(d);
  return out;
}

std::vector<uint8_t> decode_webp(const std::vector<unsigned char>& webp, int* w, int* h) {
  uint8_t* p = WebPDecodeRGBA(webp.data(), webp.size(), w, h);
  EXPECT_NE(p, nullptr);
  if (!p) return {};
  std::vector<uint8_t> out(p, p + size_t(*w) * *h * 4);
  WebPFree(p);
  return out;
}

// The image over black as JPEG sees it: lround(clamp(premultiplied, 0, 1) * 255) per colour.
std::vector<uint8_t> over_black_rgb(const Image& img) {
  std::vector<uint8_t> out;
  for (size_t p = 0; p < img.rgba.size(); p += 4)
    for (int c = 0; c < 3; ++c)
      out.push_back(static_cast<uint8_t>(std::lround(std::clamp(img.rgba[p + c], 0.0f, 1.0f) * 255.0f)));
  return out;
}

double psnr(const std::vector<uint8_t>& a, const std::vector<uint8_t>& b) {
  double se = 0;
  for (size_t i = 0; i < a.size(); ++i) se += (double(a[i]) - b[i]) * (double(a[i]) - b[i]);
  if (se == 0) return 99;
  return 10 * std::log10(255.0 * 255.0 / (se / a.size()));
}

int first_difference(const std::vector<uint8_t>& got, const std::vector<uint8_t>& want) {
  if (got.size() != want.size()) return -2;
  for (size_t i = 0; i < got.size(); ++i)
    if (got[i] != want[i]) return static_cast<int>(i);
  return -1;
}

TEST(ImageIo, FormatNamesAndMimeTypes) {
  EXPECT_EQ(format_from_path("a/b.webp"), ImageFormat::webp);
  EXPECT_EQ(format_from_path("x.PNG"), ImageFormat::png);
  EXPECT_EQ(format_from_path("x.jpeg"), ImageFormat::jpeg);
  EXPECT_THROW(format_from_path("x.gif"), std::invalid_argument);
  EXPECT_STREQ(mime_type(ImageFormat::webp), "image/webp");
  EXPECT_STREQ(mime_type(ImageFormat::png), "image/png");
  EXPECT_STREQ(mime_type(ImageFormat::jpeg), "image/jpeg");
}

// Every PNG this code writes (libdeflate's streams and deflate_runs's) decodes (CRCs checked) to
// to_rgba8 of the image, bit for bit.
TEST(ImageIo, PngRoundTripIsExact) {
  const PngFilter filters[] = {PngFilter::none, PngFilter::sub, PngFilter::up, PngFilter::paeth, PngFilter::adaptive};
  for (const Named& n : images()) {
    const std::vector<uint8_t> want = to_rgba8(n.img);
    std::vector<std::pair<std::string, std::vector<unsigned char>>> pngs;
    pngs.emplace_back("encode_image", encode_image(n.img, ImageFormat::png, 90));
    for (PngFilter f : filters)
      for (int level : {0, 1, 6, 12})
        pngs.emplace_back(std::string("deflate ") + png_filter_name(f) + " level " + std::to_string(level),
                          png_encode_deflate(want.data(), n.img.width, n.img.height, PngOptions{level, f}));
    for (PngFilter f : filters)
      pngs.emplace_back(std::string("runs ") + png_filter_name(f),
                        png_encode_deflate(want.data(), n.img.width, n.img.height, PngOptions{1, f, PngDeflate::runs}));
    pngs.emplace_back("spng", png_encode_spng(want.data(), n.img.width, n.img.height, 1));
    pngs.emplace_back("oiio", encode_image_oiio(n.img, ImageFormat::png, 90));
    for (const auto& [what, png] : pngs) {
      int w = 0, h = 0;
      const std::vector<uint8_t> got = decode_png(png, &w, &h);
      EXPECT_EQ(w, n.img.width) << n.name << ", " << what;
      EXPECT_EQ(h, n.img.height) << n.name << ", " << what;
      EXPECT_EQ(first_difference(got, want), -1) << n.name << ", " << what;
    }
  }
}

// The first pixel of a row uses the zero bytes left of it; the first row, the zero row above it:
// a 2-row image whose rows differ checks both (the decoder would reconstruct wrong bytes otherwise).
TEST(ImageIo, PngFiltersAtRowAndImageEdges) {
  Image img(3, 2);
  set(img, 0, 0, 1, 0, 0, 1), set(img, 1, 0, 0, 1, 0, 1), set(img, 2, 0, 0, 0, 1, 0.5f);
  set(img, 0, 1, 0.2f, 0.4f, 0.6f, 0.8f), set(img, 1, 1, 1, 1, 1, 1), set(img, 2, 1, 0, 0, 0, 0);
  const std::vector<uint8_t> want = to_rgba8(img);
  for (PngFilter f : {PngFilter::sub, PngFilter::up, PngFilter::paeth, PngFilter::adaptive}) {
    int w = 0, h = 0;
    for (PngDeflate d : {PngDeflate::libdeflate, PngDeflate::runs})
      EXPECT_EQ(first_difference(decode_png(png_encode_deflate(want.data(), 3, 2, PngOptions{1, f, d}), &w, &h), want), -1)
          << png_filter_name(f) << " " << png_deflate_name(d);
  }
}

// Smooth images, where JPEG's error is what its quality says; the others are noise and a 3-row
// gradient whose colour jumps by half the range per row (4:2:0 chroma cannot follow either).
bool smooth(const Named& n) { return n.name.rfind("noise", 0) != 0 && n.name != "gradient 257x3"; }

// JPEG drops alpha: it decodes to the image over black (premultiplied colour as is) within a bound
// measured on these images (libjpeg-turbo 2.1.5, 4:2:0): PSNR at quality 80 >= 35 dB on the smooth
// ones (measured 37.7 dB on the CThead frame, 43.9 gradient, 46.4 disc), >= 15 dB on the rough ones
// (measured 17.1 noise, 23.6 the 3-row gradient); more quality is no worse.
TEST(ImageIo, JpegDecodesNearTheImageOverBlack) {
  for (const Named& n : images()) {
    const std::vector<uint8_t> want = over_black_rgb(n.img);
    double previous = 0;
    for (int q : {50, 80, 95}) {
      int w = 0, h = 0, ss = -1;
      const std::vector<uint8_t> got = decode_jpeg_rgb(encode_image(n.img, ImageFormat::jpeg, q), &w, &h, &ss);
      ASSERT_EQ(w, n.img.width) << n.name;
      ASSERT_EQ(h, n.img.height) << n.name;
      EXPECT_EQ(ss, TJSAMP_420) << n.name;
      const double p = psnr(got, want);
      if (q == 80) {
        EXPECT_GE(p, smooth(n) ? 35.0 : 15.0) << n.name;
      }
      EXPECT_GE(p, previous - 0.25) << n.name << " q" << q;
      previous = p;
    }
  }
}

// The new JPEG path is as faithful as OpenImageIO's (both libjpeg-turbo, same quality tables and
// 4:2:0; their DCT and downsampling differ: decoded pixels differ by up to 11 levels, PSNR by 0.35
// dB at most on these images): PSNR at most 0.5 dB below the previous encoder's.
TEST(ImageIo, JpegAsFaithfulAsThePreviousEncoder) {
  for (const Named& n : images())
    for (int q : {80, 90}) {
      int w = 0, h = 0, s1 = 0, s2 = 0;
      const auto want = over_black_rgb(n.img);
      const auto a = decode_jpeg_rgb(encode_image(n.img, ImageFormat::jpeg, q), &w, &h, &s1);
      const auto b = decode_jpeg_rgb(encode_image_oiio(n.img, ImageFormat::jpeg, q), &w, &h, &s2);
      EXPECT_EQ(s1, s2) << n.name;
      EXPECT_GE(psnr(a, want), psnr(b, want) - 0.5) << n.name << " q" << q;
    }
}

// JPEG's input bytes are lround(clamp(premultiplied, 0, 1) * 255), vector body and scalar tail alike
// (a width whose float count is not a multiple of 16), on and next to every .5 boundary.
TEST(ImageIo, RgbxOverBlackRoundsLikeLround) {
  std::vector<float> values = {0.0f, 1.0f, -0.5f, 1.5f, 1e-30f};
  for (int k = 0; k < 256; ++k) {
    const float y = (k + 0.5f) / 255.0f;
    values.insert(values.end(), {y, std::nextafter(y, 0.0f), std::nextafter(y, 1.0f)});
  }
  Image img(static_cast<int>(values.size() / 4) + 1, 1);  // the last pixel partly zero
  std::copy(values.begin(), values.end(), img.rgba.begin());
  std::vector<uint8_t> got(img.rgba.size());
  quantize_over_black(img, got.data());
  for (size_t i = 0; i < got.size(); ++i)
    ASSERT_EQ(got[i], static_cast<uint8_t>(std::lround(std::clamp(img.rgba[i], 0.0f, 1.0f) * 255.0f))) << i;
}

// Alpha does not leak into JPEG: the same colour with a different (ignored) alpha encodes the same.
TEST(ImageIo, JpegIgnoresAlpha) {
  Image a = gradient(40, 24), b = a;
  for (size_t p = 3; p < b.rgba.size(); p += 4) b.rgba[p] = 1.0f - b.rgba[p] * 0.5f;
  EXPECT_EQ(encode_image(a, ImageFormat::jpeg, 85), encode_image(b, ImageFormat::jpeg, 85));
}

// WebP lossless (exact mode) decodes to to_rgba8 bit for bit, colour under alpha 0 included.
TEST(ImageIo, WebpLosslessRoundTripIsExact) {
  for (const Named& n : images()) {
    const std::vector<uint8_t> want = to_rgba8(n.img);
    for (int method : {0, 4}) {
      WebpOptions o;
      o.lossless = true;
      o.method = method;
      o.quality = 25;
      int w = 0, h = 0;
      const auto got = decode_webp(webp_encode(want.data(), n.img.width, n.img.height, o), &w, &h);
      EXPECT_EQ(w, n.img.width) << n.name;
      EXPECT_EQ(h, n.img.height) << n.name;
      EXPECT_EQ(first_difference(got, want), -1) << n.name << " method " << method;
    }
  }
}

// Lossy WebP (the wire's webp): alpha exact; the decoded image over black within a bound of the image
// over black, measured at quality 80: PSNR >= 32 dB on the smooth images (measured 42.2 dB on the CThead
// frame, 44.6 gradient, 51.0 disc), >= 15 dB on the rough ones (measured 18.0 noise, 23.9 the 3-row gradient).
TEST(ImageIo, WebpLossyKeepsAlphaExactly) {
  for (const Named& n : images()) {
    const std::vector<uint8_t> want = to_rgba8(n.img);
    int w = 0, h = 0;
    const auto got = decode_webp(encode_image(n.img, ImageFormat::webp, 80), &w, &h);
    ASSERT_EQ(w, n.img.width) << n.name;
    ASSERT_EQ(h, n.img.height) << n.name;
    std::vector<uint8_t> ga, wa, over;
    for (size_t p = 0; p < want.size(); p += 4) {
      ga.push_back(got[p + 3]), wa.push_back(want[p + 3]);
      for (int c = 0; c < 3; ++c) over.push_back(static_cast<uint8_t>(std::lround(got[p + c] * got[p + 3] / 255.0)));
    }
    EXPECT_EQ(first_difference(ga, wa), -1) << n.name;
    const double p = psnr(over, over_black_rgb(n.img));
    EXPECT_GE(p, smooth(n) ? 32.0 : 15.0) << n.name;
    if (std::getenv("SW_PRINT_PSNR")) std::printf("webp %-16s q80 over black %.1f dB\n", n.name.c_str(), p);
  }
}

}  // namespace
}  // namespace sw
