// module_render_test.cpp: a rank's module: window, empty modules, the encoding cache, module-local voxels.
#include "engine/module_render.h"

#include <gtest/gtest.h>

#include <climits>
#include <cstring>
#include <map>
#include <string>

#include "mpi/parallel_scene.h"
#include "phantoms.h"

namespace sw {
namespace {

using test::Frame;
using test::Scene;

View oblique(double azimuth = 35, double elevation = 25) {
  View v;
  v.azimuth = azimuth;
  v.elevation = elevation;
  v.roll = 10;
  v.width = 64;
  v.height = 56;
  v.zoom = 1.2;
  return v;
}

bool same_partial(const IntermediateImage& a, const IntermediateImage& b) {
  return a.u0 == b.u0 && a.v0 == b.v0 && a.width == b.width && a.height == b.height && a.channels == b.channels &&
         std::memcmp(a.pixels.data(), b.pixels.data(), a.pixels.size() * sizeof(float)) == 0;
}

Scene& blobs_scene() {
  static Scene s(std::make_shared<const Volume>(test::make_blobs(37, 29, 23, Vec3{1.0, 1.3, 0.8})),
                 test::ramp_tf(true, true));
  return s;
}

TEST(ModuleRender, WindowIsTheModuleRegionAndEmptyModulesDoNothing) {
  Volume v = test::make_volume(3, 3, 3, 200);
  Scene scene(std::make_shared<const Volume>(std::move(v)), test::ramp_tf(false, false));
  int empty = 0;  // empty modules checked
  for (const std::string& method : partition_method_names()) {
    Frame fr = test::make_frame(scene, oblique(), method, 8);
    for (int r = 0; r < 8; ++r) {
      const Module& m = fr.partition.modules[r];
      ModuleRenderer mr;
      IntermediateImage out;
      ModuleRenderStats st;
      ModuleRenderOptions o;
      mr.render(fr.f, fr.partition, r, scene.voxels(), scene.table, 1, fr.tables, o, out, &st);
      EXPECT_EQ(out.channels, 2);
      if (m.empty) {
        ++empty;
        EXPECT_EQ(out.width * out.height, 0) << method << " rank " << r;
        EXPECT_FALSE(st.encoded);
        EXPECT_EQ(st.rle_bytes, 0u);
        EXPECT_EQ(st.voxels_composited, 0u);
      } else {
        EXPECT_EQ(out.u0, m.region_u.lo);
        EXPECT_EQ(out.v0, m.region_v.lo);
        EXPECT_EQ(out.width, m.region_u.size());
        EXPECT_EQ(out.height, m.region_v.size());
        EXPECT_TRUE(st.encoded);
      }
    }
  }
  EXPECT_GT(empty, 0);
}

TEST(ModuleRender, EncodesOnlyTheNeededLines) {
  Scene& scene = blobs_scene();
  for (const char* method : {"sheared", "1d", "volume", "2d"}) {
    Frame fr = test::make_frame(scene, oblique(), method, 4);
    for (int r = 0; r < 4; ++r) {
      const Module& m = fr.partition.modules[r];
      ModuleRenderer mr;
      IntermediateImage out;
      ModuleRenderStats st;
      ModuleRenderOptions o;
      o.shading = true;
      mr.render(fr.f, fr.partition, r, scene.voxels(), scene.table, 1, fr.tables, o, out, &st);
      uint64_t needed = 0;  // voxels in the needed lines
      for (int k = m.slices.lo; k < m.slices.hi; ++k) needed += uint64_t(m.needed_at(k).size()) * fr.partition.n_other;
      EXPECT_EQ(st.stored_voxels, needed) << method << " rank " << r;
    }
  }
}

TEST(ModuleRender, CacheReusesTheEncodingUntilSomethingChanges) {
  Scene& scene = blobs_scene();
  Frame fr = test::make_frame(scene, oblique(), "1d", 3);
  ModuleRenderer mr;
  IntermediateImage out, again;
  ModuleRenderStats st;
  ModuleRenderOptions o;
  o.shading = true;
  mr.render(fr.f, fr.partition, 1, scene.voxels(), scene.table, 7, fr.tables, o, out, &st);
  EXPECT_TRUE(st.encoded);
  mr.render(fr.f, fr.partition, 1, scene.voxels(), scene.table, 7, fr.tables, o, again, &st);
  EXPECT_FALSE(st.encoded);  // same partition: no re-encode
  EXPECT_TRUE(same_partial(out, again));
  mr.render(fr.f, fr.partition, 1, scene.voxels(), scene.table, 8, fr.tables, o, again, &st);
  EXPECT_TRUE(st.encoded);  // new classification
  o.min_opacity = 0.01f;
  mr.render(fr.f, fr.partition, 1, scene.voxels(), scene.table, 8, fr.tables, o, again, &st);
  EXPECT_TRUE(st.encoded);  // new transparency threshold
  Frame other_axis = test::make_frame(scene, oblique(100, 5), "1d", 3);
  mr.render(other_axis.f, other_axis.partition, 1, scene.voxels(), scene.table, 8, other_axis.tables, o, again, &st);
  EXPECT_TRUE(st.encoded);  // another principal axis
}

// A nearby view inside the cached lines (halo_margin) keeps the encoding, and
// the extra lines change no pixel.
TEST(ModuleRender, MarginLetsNearbyViewsReuseTheEncoding) {
  Scene& scene = blobs_scene();
  std::map<std::string, int> reused;  // per method: ranks whose module kept its slices (the encoding must stay)
  for (const char* method : {"sheared", "volume", "2d", "slice"}) {
    Frame a = test::make_frame(scene, oblique(35, 25), method, 3);
    Frame b = test::make_frame(scene, oblique(35.4, 25.3), method, 3);
    ASSERT_EQ(a.f.axis_k, b.f.axis_k);
    for (int r = 0; r < 3; ++r) {
      ModuleRenderer cached, fresh;
      IntermediateImage out, ref;
      ModuleRenderStats st;
      ModuleRenderOptions o;
      o.shading = true;
      o.halo_margin = 4;
      cached.render(a.f, a.partition, r, scene.voxels(), scene.table, 1, a.tables, o, out, &st);
      cached.render(b.f, b.partition, r, scene.voxels(), scene.table, 1, b.tables, o, out, &st);
      if (!b.partition.modules[r].empty && a.partition.modules[r].slices == b.partition.modules[r].slices) {
        EXPECT_FALSE(st.encoded) << method << " rank " << r;
        ++reused[method];
      }
      o.halo_margin = 0;
      fresh.render(b.f, b.partition, r, scene.voxels(), scene.table, 1, b.tables, o, ref, &st);
      EXPECT_TRUE(same_partial(out, ref)) << method << " rank " << r;
    }
  }
  // Every rank of every method keeps its slices over this small step: each reuse was checked.
  EXPECT_EQ(reused, (std::map<std::string, int>{{"2d", 3}, {"sheared", 3}, {"slice", 3}, {"volume", 3}}));
}

// An encoding made a part at a time (prepare_part: the modules of an axis the view turns to next) renders
// the pixels of one made whole, and the frame that renders with it encodes nothing; parts never read a
// slice at or past the stored ones; another module starts the construction again.
TEST(ModuleRender, AnEncodingMadeAPartAtATimeRendersAsOneMadeWhole) {
  Scene& scene = blobs_scene();
  for (const char* method : {"1d", "2d", "volume", "sheared"}) {
    Frame fr = test::make_frame(scene, oblique(), method, 3);
    for (int r = 0; r < 3; ++r) {
      SCOPED_TRACE(std::string(method) + " rank " + std::to_string(r));
      const Module& m = fr.partition.modules[r];
      ModuleRenderOptions o;
      o.shading = true;
      o.halo_margin = 2;
      ModuleRenderer whole, parts;
      IntermediateImage ref, out;
      ModuleRenderStats st;
      whole.render(fr.f, fr.partition, r, scene.voxels(), scene.table, 3, fr.tables, o, ref, &st);
      if (m.empty) {
        EXPECT_EQ(parts.prepare_part(fr.f, fr.partition, r, scene.voxels(), scene.table, 3, o, INT_MAX, 1), 0);
        continue;
      }
      const ModuleVoxels voxels = scene.voxels();
      int stored = m.slices.lo + 2;  // the parts may encode the slices below this only
      int left = m.slices.size(), calls = 0;
      while (left > 0) {
        const int before = left;
        left = parts.prepare_part(fr.f, fr.partition, r, voxels, scene.table, 3, o, stored, 3);
        ++calls;
        EXPECT_GE(left, m.slices.hi - stored) << "no slice at or past the stored ones";
        EXPECT_LT(left, before);
        stored = std::min(m.slices.hi, stored + 3);
        ASSERT_LT(calls, 1000);
      }
      EXPECT_GT(calls, 1);
      parts.render(fr.f, fr.partition, r, voxels, scene.table, 3, fr.tables, o, out, &st);
      EXPECT_FALSE(st.encoded) << "the parts left the whole module encoded";
      EXPECT_TRUE(same_partial(out, ref));
      EXPECT_EQ(parts.prepare_part(fr.f, fr.partition, r, voxels, scene.table, 3, o, INT_MAX, 1), 0);
      // Another classification: the cache no longer holds it, and a construction starts again.
      EXPECT_GT(parts.prepare_part(fr.f, fr.partition, r, voxels, scene.table, 4, o, INT_MAX, 1), 0);
    }
  }
}

// A store's module (the source says which lines it stores) whose renderer holds a comparable encoding of
// the axis with most of its lines is not built again a part at a time: the turn's frame brings that
// encoding up to date, and its pixels are those of an encoding made whole. Dense voxels, another
// classification, or an encoding that lacks most of the lines (the axis's other side) still get parts.
TEST(ModuleRender, PartsAheadLeaveAComparableEncodingToTheTurnsFrame) {
  Scene& scene = blobs_scene();
  Frame before = test::make_frame(scene, oblique(35, 25), "1d", 3);
  Frame turn = test::make_frame(scene, oblique(40, 25), "1d", 3);
  ASSERT_EQ(before.f.axis_k, turn.f.axis_k);
  ModuleVoxels stored = scene.voxels();
  stored.stored_lines = [](int) { return Range{0, INT_MAX}; };  // every line of every slice
  ModuleRenderOptions o;
  o.shading = true;
  int updated = 0;  // ranks whose encoding the turn's frame brought up to date
  for (int r = 0; r < 3; ++r) {
    SCOPED_TRACE("rank " + std::to_string(r));
    if (turn.partition.modules[r].empty) continue;
    ModuleRenderer mr, whole;
    IntermediateImage out, ref;
    ModuleRenderStats st;
    mr.render(before.f, before.partition, r, stored, scene.table, 3, before.tables, o, out, &st);
    double ms = -1;
    EXPECT_EQ(mr.prepare_part(turn.f, turn.partition, r, stored, scene.table, 3, o, INT_MAX, 1, &ms), 0);
    EXPECT_EQ(ms, 0.0) << "nothing encoded ahead";
    mr.render(turn.f, turn.partition, r, stored, scene.table, 3, turn.tables, o, out, &st);
    const bool lacked = st.encoded;  // the earlier encoding lacked lines the turn needs
    updated += lacked;
    whole.render(turn.f, turn.partition, r, stored, scene.table, 3, turn.tables, o, ref, &st);
    EXPECT_TRUE(same_partial(out, ref));
    EXPECT_GT(mr.prepare_part(turn.f, turn.partition, r, stored, scene.table, 4, o, INT_MAX, 1), 0)
        << "another classification: parts again";
    ModuleRenderer dense;
    dense.render(before.f, before.partition, r, scene.voxels(), scene.table, 3, before.tables, o, out, &st);
    if (lacked) {  // the same lines encoded (the halo's), the same lack: without a store, parts ahead
      EXPECT_GT(dense.prepare_part(turn.f, turn.partition, r, scene.voxels(), scene.table, 3, o, INT_MAX, 1), 0);
    }
  }
  EXPECT_GT(updated, 0) << "the turn must need lines the earlier encoding lacks somewhere";
  // The same axis seen from its other side: the encoding lacks most of the lines, and the parts are built.
  Frame other_side = test::make_frame(scene, oblique(-35, 25), "1d", 3);
  ASSERT_EQ(before.f.axis_k, other_side.f.axis_k);
  int built = 0;
  for (int r = 0; r < 3; ++r) {
    if (other_side.partition.modules[r].empty) continue;
    ModuleRenderer mr;
    IntermediateImage out;
    ModuleRenderStats st;
    mr.render(before.f, before.partition, r, stored, scene.table, 3, before.tables, o, out, &st);
    built += mr.prepare_part(other_side.f, other_side.partition, r, stored, scene.table, 3, o, INT_MAX, 1) > 0;
  }
  EXPECT_GT(built, 0) << "an encoding that lacks most of a module's lines gets its parts";
}

// A rank that stores only its module's lines (LineSource) renders the same partial image.
TEST(ModuleRender, ModuleLocalVoxelsMatchTheDenseArrays) {
  Scene& scene = blobs_scene();
  const std::array<int, 3> dims = scene.volume->dims;
  for (const char* method : {"1d", "volume", "2d-balanced"}) {
    Frame fr = test::make_frame(scene, oblique(), method, 3);
    const ViewFactorization& f = fr.f;
    const bool cut_u = fr.partition.cut_axis == CutAxis::u;
    for (int r = 0; r < 3; ++r) {
      const Module& m = fr.partition.modules[r];
      // The rank's storage: for every (j, k) of its slices, voxels [i0, i1) of the lines it needs.
      struct Line {
        size_t at;   // offset of voxel i0 in the storage
        int i0, i1;  // voxels stored
      };
      std::vector<uint16_t> cls, nrm;
      std::vector<Line> lines(size_t(f.nj) * f.nk, Line{0, 0, 0});
      for (int k = m.slices.lo; k < m.slices.hi; ++k)
        for (int j = 0; j < f.nj; ++j) {
          Range need = m.needed_at(k);
          Range ir = cut_u ? need : (need.contains(j) ? Range{0, f.ni} : Range{});
          Line& l = lines[size_t(k) * f.nj + j];
          l = Line{cls.size(), ir.lo, ir.empty() ? ir.lo : ir.hi};
          for (int i = ir.lo; i < ir.hi; ++i) {
            int p[3];
            p[f.axis_i] = i;
            p[f.axis_j] = j;
            p[f.axis_k] = k;
            size_t n = (size_t(p[2]) * dims[1] + p[1]) * dims[0] + p[0];
            cls.push_back(scene.classes[n]);
            nrm.push_back(scene.normals[n]);
          }
        }
      ModuleVoxels local;
      local.dims = dims;
      local.line_source = [&](int j, int k) {
        const Line& l = lines[size_t(k) * f.nj + j];
        LineData d;
        d.cls = cls.data() + l.at - l.i0;  // virtual origin: voxel i = 0
        d.nrm = nrm.data() + l.at - l.i0;
        d.i_begin = l.i0;
        d.i_end = l.i1;
        return d;
      };
      ModuleRenderer a, b;
      IntermediateImage dense_out, local_out;
      ModuleRenderOptions o;
      o.shading = true;
      a.render(f, fr.partition, r, scene.voxels(), scene.table, 1, fr.tables, o, dense_out);
      b.render(f, fr.partition, r, local, scene.table, 1, fr.tables, o, local_out);
      EXPECT_TRUE(same_partial(dense_out, local_out)) << method << " rank " << r;
    }
  }
}

// Every non-zero pixel of `img` lies inside `written`'s span of its row; returns how many there are.
int visible_inside_spans(const IntermediateImage& img, const RowSpans& written) {
  EXPECT_EQ(written.lo.size(), size_t(img.height));
  if (written.lo.size() != size_t(img.height)) return 0;
  int visible = 0;
  for (int y = 0; y < img.height; ++y)
    for (int x = 0; x < img.width; ++x) {
      const float* px = img.row(y) + size_t(x) * img.channels;
      bool nz = false;
      for (int c = 0; c < img.channels; ++c) nz = nz || px[c] != 0.0f;
      if (!nz) continue;
      ++visible;
      EXPECT_TRUE(x >= written.lo[y] && x < written.hi[y]) << "pixel " << x << "," << y << " outside the spans";
    }
  return visible;
}

// Views whose module windows move and change size, across a principal-axis switch.
const std::vector<std::pair<double, double>> kWrittenViews = {{35, 25}, {37, 26}, {20, 10}, {60, 15},
                                                              {100, 5}, {102, 40}, {35, 25}};

// The replicated path reuses one partial image from frame to frame, clearing only what the
// last frame wrote (`written`): over views whose module windows move and change size (and a
// principal-axis switch), every frame equals a fresh render bit for bit, and the spans it
// leaves hold every non-zero pixel (the merge warp skips the rest).
TEST(ModuleRender, WrittenSpansClearOnlyWhatTheLastFrameWroteAndHoldEveryVisiblePixel) {
  Scene& scene = blobs_scene();
  auto whole = [&](int axis) {
    EncodeInput in;
    in.classes = scene.classes.data();
    in.normals = scene.normals.data();
    in.dims = scene.volume->dims;
    in.alpha = &scene.table.alpha;
    in.axis_k = axis;
    return AnyRle(encode_rle<VoxelShaded>(in));
  };
  const AnyRle by_axis[3] = {whole(0), whole(1), whole(2)};
  for (int P : {1, 2, 3}) {
    for (int r = 0; r < P; ++r) {
      IntermediateImage reused;
      RowSpans written;  // empty: the first frame clears all
      int visible = 0, frames = 0, axes_seen = 0;
      for (const auto& [az, el] : kWrittenViews) {
        Frame fr = test::make_frame(scene, oblique(az, el), "1d-balanced", P);
        axes_seen |= 1 << fr.f.axis_k;
        ModuleRenderOptions o;
        o.shading = true;
        o.ert_threshold = 0.95f;
        IntermediateImage fresh;
        render_module_from(by_axis[fr.f.axis_k], fr.f, fr.partition, r, scene.table, fr.tables, o, fresh, nullptr);
        render_module_from(by_axis[fr.f.axis_k], fr.f, fr.partition, r, scene.table, fr.tables, o, reused, nullptr,
                           &written);
        SCOPED_TRACE("P=" + std::to_string(P) + " rank " + std::to_string(r) + " az " + std::to_string(az));
        ASSERT_TRUE(same_partial(fresh, reused));
        visible += visible_inside_spans(reused, written);
        ++frames;
      }
      EXPECT_GT(visible, 0);
      EXPECT_EQ(frames, 7);
      EXPECT_GE(__builtin_popcount(axes_seen), 2) << "the views must cross a principal-axis switch";
    }
  }
}

// The same for the module renderer (the distributed residency, and volume blocks), strips and volume
// blocks alike (blocks put another block's pixels back after each slice), shaded and in a projection
// mode (its spans are the whole window): every frame equals a fresh renderer's, and the spans hold
// every non-zero pixel.
TEST(ModuleRender, ModuleRendererWrittenSpansClearOnlyWhatTheLastFrameWrote) {
  Scene& scene = blobs_scene();
  for (const std::string method : {"1d-balanced", "volume"})
    for (BlendMode blend : {BlendMode::composite, BlendMode::mip})
      for (int P : {1, 2, 3}) {
        if (method == "volume" && P == 1) continue;
        for (int r = 0; r < P; ++r) {
          ModuleRenderer kept;
          IntermediateImage reused;
          RowSpans written;  // empty: the first frame clears all
          int visible = 0, frames = 0, axes_seen = 0;
          for (const auto& [az, el] : kWrittenViews) {
            Frame fr = test::make_frame(scene, oblique(az, el), method, P);
            axes_seen |= 1 << fr.f.axis_k;
            ModuleRenderOptions o;
            o.shading = blend == BlendMode::composite;
            o.blend = blend;
            o.ert_threshold = 0.95f;
            FrameTables projection;
            if (blend != BlendMode::composite) build_projection_tables(blend, scene.table, &projection);
            const FrameTables& tables = blend == BlendMode::composite ? fr.tables : projection;
            ModuleRenderer fresh_renderer;
            IntermediateImage fresh;
            fresh_renderer.render(fr.f, fr.partition, r, scene.voxels(), scene.table, 1, tables, o, fresh);
            kept.render(fr.f, fr.partition, r, scene.voxels(), scene.table, 1, tables, o, reused, nullptr, &written);
            SCOPED_TRACE(method + " " + std::string(blend_mode_name(blend)) + " P=" + std::to_string(P) + " rank " +
                         std::to_string(r) + " az " + std::to_string(az));
            ASSERT_TRUE(same_partial(fresh, reused));
            visible += visible_inside_spans(reused, written);
            ++frames;
          }
          EXPECT_EQ(frames, 7);
          EXPECT_GE(__builtin_popcount(axes_seen), 2) << "the views must cross a principal-axis switch";
          if (r == 0) {
            EXPECT_GT(visible, 0);
          }
        }
      }
}

TEST(ModuleRender, RejectsBadInputs) {
  Scene& scene = blobs_scene();
  Frame fr = test::make_frame(scene, oblique(), "1d", 2);
  ModuleRenderer mr;
  IntermediateImage out;
  ModuleRenderOptions o;
  EXPECT_THROW(mr.render(fr.f, fr.partition, 2, scene.voxels(), scene.table, 1, fr.tables, o, out),
               std::invalid_argument);
  ModuleVoxels no_normals = scene.voxels();
  no_normals.normals = nullptr;
  o.shading = true;
  EXPECT_THROW(mr.render(fr.f, fr.partition, 0, no_normals, scene.table, 1, fr.tables, o, out), std::invalid_argument);
  ModuleVoxels wrong = scene.voxels();
  wrong.dims = {5, 5, 5};
  EXPECT_THROW(mr.render(fr.f, fr.partition, 0, wrong, scene.table, 1, fr.tables, o, out), std::invalid_argument);
}

}  // namespace
}  // namespace sw
