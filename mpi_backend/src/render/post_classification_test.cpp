// post_classification_test.cpp: post-classified compositing (RenderOptions::classification post): its
// transparent-run skipping changes no pixel, it falls back to pre-classification where it does not
// apply, it changes the image, and it lowers the error against the (post-classified) reference on a
// sharp opaque ball.
#include "render/post_classification.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <memory>
#include <vector>

#include "phantoms.h"
#include "reference/reference_raycast.h"
#include "render/renderer.h"
#include "render/rle.h"
#include "render/warp.h"

namespace sw {
namespace {

const std::vector<std::pair<double, double>> kViews = {{20, 10}, {100, 5}, {135, 60}, {250, -35}};

View view_of(std::pair<double, double> v, int size) {
  View view;
  view.azimuth = v.first;
  view.elevation = v.second;
  view.width = view.height = size;
  return view;
}

double max_diff(const Image& a, const Image& b) {
  double d = 0;
  for (size_t n = 0; n < a.rgba.size(); ++n) d = std::max(d, double(std::fabs(a.rgba[n] - b.rgba[n])));
  return d;
}

// Columns [u0, u0 + w) of rows [v0, v0 + h) of an image `width` pixels wide, C floats a pixel.
std::vector<float> window_of(const std::vector<float>& image, int width, int u0, int w, int v0, int h, int C) {
  std::vector<float> out;
  for (int y = v0; y < v0 + h; ++y) {
    const auto row = image.begin() + (size_t(y) * width + u0) * C;
    out.insert(out.end(), row, row + size_t(w) * C);
  }
  return out;
}

// What a post-classified shaded encoding is made of (the renderer's steps, written out), and the
// encoding along one axis.
struct PostEncoding {
  PostEncoding(const Volume& vol, const TransferFunction& tf)
      : v(vol),
        q(make_quantizer(vol, tf, 0)),
        classes(quantize_volume(vol, q)),
        normals(compute_normals(vol)),
        table(build_classification_table(tf, vol, q, true)),
        visible(post_visibility(table, 0.0f)) {}
  RleVolume<VoxelShaded> encode(int axis) const {
    EncodeInput in;
    in.classes = classes.data();
    in.normals = normals.data();
    in.dims = v.dims;
    in.alpha = &visible.alpha;
    in.min_opacity = visible.min_opacity;
    in.keep_footprint = visible.keep_footprint;
    in.axis_k = axis;
    return encode_rle<VoxelShaded>(in);
  }
  const Volume& v;
  ClassQuantizer q;
  std::vector<uint16_t> classes, normals;
  ClassificationTable table;
  VoxelVisibility visible;
};

// Skipping (the encoding's runs by the visible hull and its footprints, and a sample with a missing
// tap taken as transparent) gives exactly the image of an encoding that keeps every voxel, for a
// transfer function whose transparent values all lie below the visible ones; colour and grey
// (4 and 2 channels), shaded and not, the voxel slices and interpolated ones, ERT off and 0.95.
TEST(PostClassification, SkippingTransparentRunsChangesNoPixel) {
  auto vol = std::make_shared<Volume>(test::make_blobs(27, 23, 15, {1, 1.2, 2}));
  for (const bool colour : {true, false})
    for (const bool shading : {true, false}) {
      Renderer r(vol);
      r.set_transfer_function(test::ramp_tf(colour, shading));
      size_t visible = 0;
      for (const int samples : {1, 2})
        for (const float ert : {1.0f, 0.95f})
          for (const auto& v : kViews) {
            RenderOptions o;
            o.classification = Classification::post;
            o.slice_samples = samples;
            o.ert_threshold = ert;
            RenderOptions all = o;
            all.leave_out.transparent_runs = false;
            RenderStats st, st_all;
            const Image skipped = r.render(view_of(v, 48), o, &st), kept = r.render(view_of(v, 48), all, &st_all);
            SCOPED_TRACE(std::string(colour ? "colour" : "grey") + (shading ? " shaded" : "") + " samples " +
                         std::to_string(samples) + " ert " + std::to_string(ert));
            ASSERT_EQ(skipped.rgba, kept.rgba) << max_diff(skipped, kept);
            EXPECT_LT(st.rle_voxels, st_all.rle_voxels) << "the skip must leave voxels out";
            EXPECT_EQ(st.channels, colour ? 4 : 2);
            for (size_t n = 3; n < skipped.rgba.size(); n += 4) visible += skipped.rgba[n] > 0.1f;
          }
      EXPECT_GT(visible, 1000u) << "the phantom must be seen";
    }
}

// Where it does not apply (gradient opacity; projections) the renderer composites pre-classified;
// where it does, the image changes.
TEST(PostClassification, FallsBackWhereItDoesNotApplyAndChangesTheImageWhereItDoes) {
  auto vol = std::make_shared<Volume>(test::make_blobs(24, 20, 18));
  TransferFunction tf = test::ramp_tf(true, true);
  Renderer r(vol);
  r.set_transfer_function(tf);
  RenderOptions pre, post;
  post.classification = Classification::post;
  const View v = view_of(kViews[0], 40);
  EXPECT_GT(max_diff(r.render(v, pre), r.render(v, post)), 1e-2) << "post-classification changes the image";
  for (BlendMode m : {BlendMode::mip, BlendMode::average}) {
    RenderOptions a = pre, b = post;
    a.blend = b.blend = m;
    EXPECT_EQ(r.render(v, a).rgba, r.render(v, b).rgba) << blend_mode_name(m);
  }
  tf.gradient_opacity = {{0.0, 0.2}, {1.0, 1.0}};
  r.set_transfer_function(tf);
  EXPECT_EQ(r.render(v, pre).rgba, r.render(v, post).rgba) << "gradient opacity: pre-classified";
}

// encoding_magnitudes gives each record the magnitude of the voxel it encodes, on every axis.
TEST(PostClassification, EncodingMagnitudesFollowTheRecords) {
  const Volume v = test::make_blobs(21, 17, 13, {1, 1.2, 2});
  const TransferFunction tf = test::ramp_tf(true, true);
  const PostEncoding post(v, tf);
  const std::vector<uint16_t>& classes = post.classes;
  const std::vector<uint16_t>& normals = post.normals;
  const ClassificationTable& table = post.table;
  std::vector<float> id(v.voxel_count());
  for (size_t o = 0; o < id.size(); ++o) id[o] = float(o);  // exact below 2^24
  for (int axis = 0; axis < 3; ++axis) {
    const RleVolume<VoxelShaded> rle = post.encode(axis);
    const std::vector<float> m = encoding_magnitudes(rle, id);
    ASSERT_EQ(m.size(), rle.voxels.size());
    ASSERT_GT(m.size(), 100u);
    size_t stored = 0;
    for (size_t r = 0; r < m.size(); ++r) {
      if (rle.voxels[r].cls >= table.alpha.size()) continue;  // a gap inside a run: no voxel
      ++stored;
      const size_t o = size_t(m[r]);
      ASSERT_EQ(classes[o], rle.voxels[r].cls) << "axis " << axis << " record " << r;
      ASSERT_EQ(normals[o], rle.voxels[r].normal) << "axis " << axis << " record " << r;
    }
    EXPECT_GT(stored, 100u);
    const std::vector<float> g = gradient_magnitudes(v);
    const std::vector<float> mg = encoding_magnitudes(rle, g);
    for (size_t r = 0; r < m.size(); ++r) ASSERT_EQ(mg[r], g[size_t(m[r])]);
  }
}

// encode_normal_fast quantises a direction to encode_normal's cell (any length), and the zero vector
// to kNoNormal.
TEST(PostClassification, FastNormalCodesAreEncodeNormals) {
  const float* dir = normal_directions();
  size_t differ = 0;
  for (int c = 0; c < kNormalCount; ++c)
    for (const float scale : {1.0f, 2.5f, 1e-3f}) {
      const float x = dir[3 * c] * scale, y = dir[3 * c + 1] * scale, z = dir[3 * c + 2] * scale;
      differ += encode_normal_fast(x, y, z) != encode_normal(Vec3{x, y, z});
    }
  EXPECT_EQ(differ, 0u);
  for (const Vec3 n : {Vec3{0.3, -0.5, 0.8}, Vec3{-0.9, 0.1, -0.2}, Vec3{0, 0, -1}, Vec3{0.577, 0.577, -0.577}})
    EXPECT_EQ(encode_normal_fast(float(n.x), float(n.y), float(n.z)), encode_normal(n));
  EXPECT_EQ(encode_normal_fast(0, 0, 0), kNoNormal);
  EXPECT_EQ(dir[3 * kNoNormal] + dir[3 * kNoNormal + 1] + dir[3 * kNoNormal + 2], 0.0f);
}

// The taps' gradients interpolated as vectors (magnitudes given): only the magnitudes' ratios matter
// (all of them times 4, a power of two: the same pixels), the volume's own change the image, and a
// zero magnitude everywhere is unlit (diffuse 1, specular 0), as the reference lights a zero gradient.
TEST(PostClassification, GradientMagnitudesWeightTheNormals) {
  const Volume v = test::make_blobs(27, 23, 15, {1, 1.2, 2});
  TransferFunction tf = test::ramp_tf(true, true);
  tf.shading.specular = 0.4;
  const PostEncoding post(v, tf);
  const ClassificationTable& table = post.table;
  for (const auto& vs : kViews) {
    const View view = view_of(vs, 48);
    const ViewFactorization f = factorize(image_from_voxel(view, v.dims, v.spacing), v.dims, v.spacing);
    const RleVolume<VoxelShaded> rle = post.encode(f.axis_k);
    FrameTables frame;
    build_frame_tables(table, f.sample_length, view.world_from_volume_rotation(), &frame);
    PostTables pt;
    build_post_tables(table, frame, 0.0f, 4, &pt);
    auto render = [&](const float* mag, const FrameTables* unlit) {
      PostTables t = pt;
      if (unlit) t.shade = unlit->shade.data(), t.direct = false;  // lit by the (unlit) table's codes
      IntermediateImage inter;
      inter.reset(0, 0, f.inter_width, f.inter_height, 4);
      composite_slices_post(rle, f, t, 1.0f, 0, f.nk, inter, nullptr, mag);
      return inter.pixels;
    };
    const std::vector<float> none = render(nullptr, nullptr);
    const std::vector<float> own = encoding_magnitudes(rle, gradient_magnitudes(v));
    std::vector<float> own4 = own;
    for (float& m : own4) m *= 4;
    const std::vector<float> zero(rle.voxels.size(), 0.0f);
    const std::vector<float> weighted = render(own.data(), nullptr);
    EXPECT_EQ(weighted, render(own4.data(), nullptr)) << "magnitudes times 4";
    double d_own = 0, lit = 0;
    for (size_t n = 0; n < none.size(); ++n) {
      d_own = std::max(d_own, double(std::fabs(none[n] - weighted[n])));
      lit += none[n];
    }
    EXPECT_GT(lit, 10.0) << "the phantom must be seen";
    EXPECT_GT(d_own, 1e-3) << "the gradients' magnitudes";
    FrameTables unlit = frame;  // every normal lit as unshaded
    for (size_t n = 0; n < unlit.shade.size(); n += 2) unlit.shade[n] = 1.0f, unlit.shade[n + 1] = 0.0f;
    const std::vector<float> flat = render(nullptr, &unlit), zero_m = render(zero.data(), nullptr);
    double d_zero = 0;  // without magnitudes the diffuse factor is the weights' sum, 1 to rounding
    for (size_t n = 0; n < flat.size(); ++n) d_zero = std::max(d_zero, double(std::fabs(flat[n] - zero_m[n])));
    EXPECT_LT(d_zero, 1e-5) << "zero magnitudes: unlit";
    // Direct lighting (the model of build_frame_tables at the sample's own gradient) against the table's
    // codes interpolated bilinearly: the same shading to the codes' quantisation, not the same numbers.
    ASSERT_TRUE(pt.direct) << "a lit frame with a whole exponent lights directly";
    PostTables by_codes = pt;
    by_codes.direct = false;
    IntermediateImage inter;
    inter.reset(0, 0, f.inter_width, f.inter_height, 4);
    composite_slices_post(rle, f, by_codes, 1.0f, 0, f.nk, inter, nullptr, own.data());
    double d_codes = 0;
    for (size_t n = 0; n < weighted.size(); ++n)
      d_codes = std::max(d_codes, double(std::fabs(weighted[n] - inter.pixels[n])));
    EXPECT_GT(d_codes, 0.0) << "direct lighting is not the table";
    EXPECT_LT(d_codes, 0.02) << "direct lighting is the table's model";
  }
}

// The loop that takes 8 neighbouring pixels a step (colour, gradients' magnitudes: cthead's case, in an
// AVX2 build) computes each pixel as the one-pixel loop does (the same steps per lane; the compiler may
// fuse a multiply-add differently: within 1e-6), at ERT off and 0.95; and with it, a window of rows and a
// slab of slices composite exactly the pixels of the whole (slabs front to back into one image).
TEST(PostClassification, BlocksOfEightEqualTheOnePixelLoopAndSlabsTheWhole) {
  const Volume v = test::make_blobs(41, 37, 19, {1, 1.2, 2});
  TransferFunction tf = test::ramp_tf(true, true);
  tf.shading.specular = 0.4;
  const PostEncoding post(v, tf);
  const std::vector<float> per_voxel = gradient_magnitudes(v);
  size_t lanes = 0, visible = 0;
  for (const auto& vs : kViews) {
    const View view = view_of(vs, 64);
    const ViewFactorization f = factorize(image_from_voxel(view, v.dims, v.spacing), v.dims, v.spacing);
    const RleVolume<VoxelShaded> rle = post.encode(f.axis_k);
    const std::vector<float> mag = encoding_magnitudes(rle, per_voxel);
    FrameTables frame;
    build_frame_tables(post.table, f.sample_length, view.world_from_volume_rotation(), &frame);
    PostTables pt;
    build_post_tables(post.table, frame, 0.0f, 4, &pt);
    for (const float ert : {1.0f, 0.95f}) {
      // Rows [v0, v1) of the intermediate image, slices [k0, k1) (k0 < 0: the whole volume in one call).
      auto render = [&](bool one_pixel, int v0, int v1, int k_split) {
        PostTables t = pt;
        t.one_pixel = one_pixel;
        IntermediateImage inter;
        inter.reset(0, v0, f.inter_width, v1 - v0, 4);
        if (k_split < 0) {
          composite_slices_post(rle, f, t, ert, 0, f.nk, inter, nullptr, mag.data());
        } else {  // the slab holding the front slice first
          const bool zero_in_front = f.slice_at(0) < k_split;
          const int ranges[2][2] = {{0, k_split}, {k_split, f.nk}};
          for (int s = 0; s < 2; ++s) {
            const int* r = ranges[zero_in_front ? s : 1 - s];
            composite_slices_post(rle, f, t, ert, r[0], r[1], inter, nullptr, mag.data());
          }
        }
        return inter.pixels;
      };
      const int h = f.inter_height;
      const std::vector<float> block = render(false, 0, h, -1), one = render(true, 0, h, -1);
      ASSERT_EQ(block.size(), one.size());
      double d = 0;
      for (size_t n = 0; n < block.size(); ++n) {
        d = std::max(d, double(std::fabs(block[n] - one[n])));
        if (n % 4 == 3 && one[n] > 0) ++visible;
      }
      lanes += block.size() / 4;
      EXPECT_LT(d, 1e-6) << "view " << vs.first << ", ERT " << ert;
      // A window of rows (the lower half) and two slabs: the whole's pixels, bitwise.
      const std::vector<float> lower = render(false, h / 2, h, -1);
      EXPECT_TRUE(std::equal(lower.begin(), lower.end(), block.begin() + size_t(h / 2) * f.inter_width * 4))
          << "a window of rows, view " << vs.first;
      EXPECT_EQ(render(false, 0, h, f.nk / 2), block) << "two slabs, view " << vs.first;
    }
  }
  EXPECT_GT(visible, lanes / 10) << "the phantom must cover the image";
}

// The 8-pixel rows straight from the records (PostRecords) give the pixels of the 8-pixel rows from fetched
// line slots bit for bit, with the same samples counted, and say they ran (CompositeStats::direct_composited;
// a build without AVX2 has no 8-pixel rows: there the records are not read, and say so, with the same pixels):
// the whole image, a window of columns and rows, two slabs, ERT 1 and 0.95. The records hold each record's
// value-axis position (gap records: below every sum of positions) and its gradient m n.
TEST(PostClassification, RowsFromTheRecordsEqualRowsFromFetchedSlots) {
  const bool rows = composite_has_direct_rows();  // the records' 8-pixel rows are built
  const Volume v = test::make_blobs(41, 37, 19, {1, 1.2, 2});
  TransferFunction tf = test::ramp_tf(true, true);
  tf.shading.specular = 0.4;
  const PostEncoding post(v, tf);
  const std::vector<float> per_voxel = gradient_magnitudes(v);
  uint64_t samples = 0;
  size_t gaps = 0;
  for (const auto& vs : kViews) {
    const View view = view_of(vs, 64);
    const ViewFactorization f = factorize(image_from_voxel(view, v.dims, v.spacing), v.dims, v.spacing);
    const RleVolume<VoxelShaded> rle = post.encode(f.axis_k);
    const std::vector<float> mag = encoding_magnitudes(rle, per_voxel);
    const PostRecords rec = post_records(rle, post.table, mag.data());
    FrameTables frame;
    build_frame_tables(post.table, f.sample_length, view.world_from_volume_rotation(), &frame);
    PostTables pt;
    build_post_tables(post.table, frame, 0.0f, 4, &pt);
    ASSERT_EQ(rec.count, rle.voxels.size());
    for (size_t n = 0; n < rec.count; ++n) {
      const VoxelShaded& r = rle.voxels[n];
      const float pos = pt.position[r.cls];
      if (pos < 0) {
        ++gaps;
        EXPECT_LT(rec.positions()[n], -1e38f) << "record " << n;
      } else {
        EXPECT_EQ(rec.positions()[n], pos) << "record " << n;
      }
      for (int c = 0; c < 3; ++c) {
        const float g = mag[n] * normal_directions()[size_t(r.normal) * 3 + c];
        EXPECT_EQ(float(rec.gradients(c)[n]), gradient_precision(g));
        EXPECT_LE(std::fabs(float(rec.gradients(c)[n]) - g), std::fabs(g) * 0x1p-11f) << "half precision";
      }
    }
    for (const float ert : {1.0f, 0.95f}) {
      // Window [u0, u0 + w) x [v0, v0 + h), slices split at k_split (< 0: one call).
      auto render = [&](const PostRecords* records, int u0, int w, int v0, int h, int k_split, CompositeStats* cs) {
        IntermediateImage inter;
        inter.reset(u0, v0, w, h, 4);
        if (k_split < 0) {
          composite_slices_post(rle, f, pt, ert, 0, f.nk, inter, cs, mag.data(), records);
        } else {  // the slab holding the front slice first
          const bool zero_in_front = f.slice_at(0) < k_split;
          const int ranges[2][2] = {{0, k_split}, {k_split, f.nk}};
          for (int s = 0; s < 2; ++s) {
            const int* r = ranges[zero_in_front ? s : 1 - s];
            composite_slices_post(rle, f, pt, ert, r[0], r[1], inter, cs, mag.data(), records);
          }
        }
        return inter.pixels;
      };
      const int W = f.inter_width, H = f.inter_height;
      CompositeStats from_slots, from_records;
      const std::vector<float> slots = render(nullptr, 0, W, 0, H, -1, &from_slots);
      EXPECT_EQ(render(&rec, 0, W, 0, H, -1, &from_records), slots) << "view " << vs.first << ", ERT " << ert;
      EXPECT_EQ(from_records.voxels_composited, from_slots.voxels_composited);
      EXPECT_EQ(from_records.direct_composited, rows ? from_records.voxels_composited : 0u);
      EXPECT_EQ(from_slots.direct_composited, 0u);
      samples += from_records.voxels_composited;
      EXPECT_EQ(render(&rec, 0, W, 0, H, f.nk / 2, nullptr), slots) << "two slabs, view " << vs.first;
      const int u0 = W / 3, w = W / 2, v0 = H / 4, h = H / 2;
      const std::vector<float> window = render(&rec, u0, w, v0, h, -1, nullptr);
      EXPECT_TRUE(window_of(slots, W, u0, w, v0, h, 4) == window)
          << "a window of columns and rows, view " << vs.first << ", ERT " << ert;
    }
  }
  EXPECT_GT(samples, 1000u) << "the phantom must be composited";
  EXPECT_GT(gaps, 0u) << "the runs must hold gap records";
}

// Grey unshaded records (positions only: MR's grey ramps): the rows from the records give the pixels of the
// one-pixel loop over fetched slots, within 1e-6 (the same steps in 8 lanes), the same samples counted, and say
// they ran (without AVX2: that they did not); a window of columns and rows equals the whole bit for bit.
TEST(PostClassification, GreyRowsFromTheRecordsEqualTheOnePixelLoop) {
  const bool rows = composite_has_direct_rows();  // the records' 8-pixel rows are built
  const Volume v = test::make_blobs(41, 37, 19, {1, 1.2, 2});
  const TransferFunction tf = test::ramp_tf(false, false);
  const ClassQuantizer q = make_quantizer(v, tf, 0);
  const std::vector<uint16_t> classes = quantize_volume(v, q);
  const ClassificationTable table = build_classification_table(tf, v, q, false);
  ASSERT_TRUE(table.grey);
  const VoxelVisibility visible = post_visibility(table, 0.0f);
  uint64_t samples = 0;
  for (const auto& vs : kViews) {
    const View view = view_of(vs, 64);
    const ViewFactorization f = factorize(image_from_voxel(view, v.dims, v.spacing), v.dims, v.spacing);
    EncodeInput in;
    in.classes = classes.data();
    in.dims = v.dims;
    in.alpha = &visible.alpha;
    in.min_opacity = visible.min_opacity;
    in.keep_footprint = visible.keep_footprint;
    in.axis_k = f.axis_k;
    const RleVolume<VoxelUnshaded> rle = encode_rle<VoxelUnshaded>(in);
    const PostRecords rec = post_records(rle, table, nullptr);
    ASSERT_EQ(rec.count, rle.voxels.size());
    EXPECT_TRUE(rec.gradient.empty());
    FrameTables frame;
    build_frame_tables(table, f.sample_length, view.world_from_volume_rotation(), &frame);
    PostTables pt;
    build_post_tables(table, frame, 0.0f, 2, &pt);
    for (const float ert : {1.0f, 0.95f}) {
      auto render = [&](const PostRecords* records, int u0, int w, int v0, int h, CompositeStats* cs) {
        IntermediateImage inter;
        inter.reset(u0, v0, w, h, 2);
        composite_slices_post(rle, f, pt, ert, 0, f.nk, inter, cs, nullptr, records);
        return inter.pixels;
      };
      const int W = f.inter_width, H = f.inter_height;
      CompositeStats from_slots, from_records;
      const std::vector<float> one = render(nullptr, 0, W, 0, H, &from_slots);
      const std::vector<float> blocks = render(&rec, 0, W, 0, H, &from_records);
      ASSERT_EQ(blocks.size(), one.size());
      double d = 0;
      for (size_t n = 0; n < one.size(); ++n) d = std::max(d, double(std::fabs(blocks[n] - one[n])));
      EXPECT_LT(d, 1e-6) << "view " << vs.first << ", ERT " << ert;
      EXPECT_EQ(from_records.voxels_composited, from_slots.voxels_composited);
      EXPECT_EQ(from_records.direct_composited, rows ? from_records.voxels_composited : 0u);
      EXPECT_EQ(from_slots.direct_composited, 0u);
      samples += from_records.voxels_composited;
      const int u0 = W / 3, w = W / 2, v0 = H / 4, h = H / 2;
      const std::vector<float> window = render(&rec, u0, w, v0, h, nullptr);
      EXPECT_TRUE(window_of(blocks, W, u0, w, v0, h, 2) == window)
          << "a window of columns and rows, view " << vs.first << ", ERT " << ert;
    }
  }
  EXPECT_GT(samples, 1000u) << "the phantom must be composited";
}

// An opaque shaded ball with a sharp edge on 1:1:2 voxels, slice_samples 2: classifying the
// resampled value cuts the surface where the reference's iso-surface is, instead of spreading each
// opaque voxel over its footprint; the error against the reference falls.
TEST(PostClassification, LowersTheErrorOnASharpOpaqueBall) {
  Volume ball = test::make_volume(40, 40, 20, 0, {1, 1, 2});
  for (int z = 0; z < 20; ++z)
    for (int y = 0; y < 40; ++y)
      for (int x = 0; x < 40; ++x) {
        const double p[3] = {x - 19.5, y - 19.5, (z - 9.5) * 2};
        const double rr = std::sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2]);
        ball.data[ball.index(x, y, z)] = static_cast<float>(std::clamp(255 * (15 - rr) / 3, 0.0, 255.0));
      }
  auto vol = std::make_shared<Volume>(std::move(ball));
  TransferFunction tf;
  tf.domain = TfDomain::absolute;
  tf.opacity = {{100, 0.0}, {130, 1.0}};  // a near-binary surface, as ct-bone
  tf.color = {{0, {0.9, 0.85, 0.72}}, {255, {0.9, 0.85, 0.72}}};
  tf.shading.enabled = true;
  tf.shading.specular = 0.3;
  tf.shading.shininess = 20;
  ReferenceRaycaster ref(vol, tf);
  Renderer r(vol);
  r.set_transfer_function(tf);
  double se[2] = {0, 0}, n = 0;
  for (const auto& v : kViews) {
    const Image want = ref.render(view_of(v, 64), {});
    for (int s = 0; s < 2; ++s) {
      RenderOptions o;
      o.slice_samples = 2;
      o.classification = s == 0 ? Classification::pre : Classification::post;
      const Image got = r.render(view_of(v, 64), o);
      for (size_t p = 0; p < want.rgba.size(); p += 4)
        for (int c = 0; c < 3; ++c) {
          const double d = 255.0 * (std::clamp(got.rgba[p + c], 0.0f, 1.0f) - std::clamp(want.rgba[p + c], 0.0f, 1.0f));
          se[s] += d * d;
          if (s == 0) n += 1;
        }
    }
  }
  const double pre_rmse = std::sqrt(se[0] / n), post_rmse = std::sqrt(se[1] / n);
  std::printf("sharp ball RMSE, slice_samples 2: pre-classified %.3f, post-classified %.3f\n", pre_rmse, post_rmse);
  EXPECT_LT(post_rmse, 0.85 * pre_rmse);
}

}  // namespace
}  // namespace sw
