// render_match_test.cpp: the halo and final-pixel ownership reproduce the serial renderer bit for bit.
//
// For every strip of a merge partition (sheared, 1d, 1d-balanced) and every grid
// column of 2d / 2d-balanced, the volume is reduced to the voxels the strip
// reads (its `needed` ranges; everything else made transparent) and rendered
// with the serial renderer. The final pixels the strip owns must equal the
// full render exactly: proof that the halo covers every bilinear tap of the
// composite and of the warp, and that ownership follows the warp's own (u, v).
#include <gtest/gtest.h>

#include <cstring>
#include <map>
#include <memory>
#include <random>

#include "partition/column_cost.h"
#include "partition/metrics.h"
#include "partition/partition.h"
#include "partition/testing.h"
#include "phantoms.h"
#include "render/renderer.h"

namespace sw {
namespace {

// The volume with every voxel outside `keep` (per slice k: lines along the cut axis) set to 0.
Volume masked(const Volume& vol, const ViewFactorization& f, CutAxis axis, const std::vector<const Module*>& group) {
  Volume out = vol;
  for (int z = 0; z < vol.dims[2]; ++z)
    for (int y = 0; y < vol.dims[1]; ++y)
      for (int x = 0; x < vol.dims[0]; ++x) {
        int p[3] = {x, y, z};
        int k = p[f.axis_k], line = axis == CutAxis::u ? p[f.axis_i] : p[f.axis_j];
        bool keep = false;
        for (const Module* m : group) keep = keep || m->needed_at(k).contains(line);
        if (!keep) out.data[vol.index(x, y, z)] = 0;  // below the ramp's first opacity: transparent
      }
  return out;
}

TEST(RenderMatch, StripsReproduceSerialPixelsExactly) {
  Volume vol = test::make_blobs(29, 23, 17, Vec3{1, 1.2, 1.7});
  TransferFunction tf = test::ramp_tf(true, false);
  RenderOptions opt;  // exact: no early termination, no opacity threshold
  Renderer serial(std::make_shared<Volume>(vol));
  serial.set_transfer_function(tf);
  std::vector<uint8_t> mask(vol.data.size());
  for (size_t n = 0; n < mask.size(); ++n) mask[n] = tf.opacity_at(vol.data[n]) > 0;
  CostProjections proj = cost_projections(mask, vol.dims);

  std::mt19937 rng(5);
  int checked = 0;  // strips compared
  for (int trial = 0; trial < 6; ++trial) {
    View view = test::random_view(rng);
    if (trial == 0) {
      view.azimuth = 35;
      view.elevation = 25;
      view.roll = 0;
    }
    Image full = serial.render(view, opt);
    ViewFactorization f = test::view_factorization(view, vol.dims, vol.spacing);
    for (const char* method : {"sheared", "1d", "1d-balanced", "2d", "2d-balanced"})
      for (int P : {2, 3, 5, 8}) {
        SCOPED_TRACE(std::string(method) + " P=" + std::to_string(P) + " trial " + std::to_string(trial));
        PartitionOptions o;
        o.ranks = P;
        o.cost = &proj;
        if (std::string(method).rfind("2d", 0) == 0) o.grid = Grid{P == 8 ? 2 : 1, P == 8 ? 4 : P};
        Partition part = make_partition(method, f, o);
        std::vector<int> owner = final_owner_map(part, f, view.width, view.height);
        std::map<int, std::vector<const Module*>> groups;  // grid column -> its modules
        for (const Module& m : part.modules) groups[m.col].push_back(&m);
        for (auto& g : groups) {
          int root = -1;  // rank holding the column's final pixels
          for (const Module* m : g.second)
            if (m->owns_final) root = m->rank;
          if (root < 0) continue;
          Renderer r(std::make_shared<Volume>(masked(vol, f, part.cut_axis, g.second)));
          r.set_transfer_function(tf);
          Image img = r.render(view, opt);
          int owned = 0;
          for (int y = 0; y < view.height; ++y)
            for (int x = 0; x < view.width; ++x) {
              if (owner[size_t(y) * view.width + x] != root) continue;
              ++owned;
              ASSERT_EQ(std::memcmp(img.pixel(x, y), full.pixel(x, y), 4 * sizeof(float)), 0)
                  << "column " << g.first << " pixel (" << x << ", " << y << ")";
            }
          checked += owned > 0;
        }
      }
  }
  EXPECT_GT(checked, 300);
}

}  // namespace
}  // namespace sw
