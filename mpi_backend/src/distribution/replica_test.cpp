// replica_test.cpp: an axis encoded a part at a time, on several ranks, is the whole encoding.
#include "distribution/replica.h"

#include <gtest/gtest.h>

#include <cstring>
#include <mutex>

#include "comm/loopback_comm.h"
#include "phantoms.h"
#include "transfer/transfer_function.h"

namespace sw {
namespace {

template <class Voxel>
void expect_same(const AnyRle& a, const AnyRle& b, const std::string& what) {
  const auto* x = std::get_if<RleVolume<Voxel>>(&a);
  const auto* y = std::get_if<RleVolume<Voxel>>(&b);
  ASSERT_TRUE(x && y) << what;
  EXPECT_EQ(x->k_begin, y->k_begin) << what;
  EXPECT_EQ(x->k_end, y->k_end) << what;
  EXPECT_EQ(x->line_runs, y->line_runs) << what;
  ASSERT_EQ(x->runs.size(), y->runs.size()) << what;
  for (size_t n = 0; n < x->runs.size(); ++n) {
    EXPECT_EQ(x->runs[n].begin, y->runs[n].begin) << what;
    EXPECT_EQ(x->runs[n].end, y->runs[n].end) << what;
    EXPECT_EQ(x->runs[n].data, y->runs[n].data) << what;
  }
  ASSERT_EQ(x->voxels.size(), y->voxels.size()) << what;
  EXPECT_EQ(0, std::memcmp(x->voxels.data(), y->voxels.data(), x->voxels.size() * sizeof(Voxel))) << what;
  EXPECT_EQ(x->stored_voxels, y->stored_voxels) << what;
  EXPECT_EQ(x->max_line_runs, y->max_line_runs) << what;
}

TEST(VolumeReplica, AnAxisEncodedInPartsOnSeveralRanksIsTheWholeEncoding) {
  Volume v = test::make_blobs(21, 18, 13);
  const ClassQuantizer q = make_quantizer(v);
  const ClassificationTable table = build_classification_table(test::ramp_tf(false, false), v, q, true);
  for (int P : {1, 2, 3}) {
    std::mutex m;
    run_loopback(P, [&](Communicator& comm) {
      const SlabRange range = home_slab(v.dims[2], P, comm.rank());
      const int za = std::max(0, range.z_begin - 1), zb = std::min(v.dims[2], range.z_end + 1);
      Volume slab = v;
      slab.dims[2] = zb - za;
      const size_t plane = size_t(v.dims[0]) * v.dims[1];
      slab.data.assign(v.data.begin() + plane * za, v.data.begin() + plane * zb);
      const HomeSlab home = classify_slab(slab, za, v.dims, range, q);
      VolumeReplica parts(comm, home), whole(comm, home), weighted(comm, home);
      EncodingKey key{1, table.alpha, 0.02f, true, VoxelRegion{}};
      for (int k = 0; k < 3; ++k) {
        const std::string what = "P=" + std::to_string(P) + " axis " + std::to_string(k);
        // 4 slices a call, then the rest at once (a frame that needs the axis finishes it).
        EXPECT_FALSE(parts.encode_some_together(comm, k, key, 4)) << what;  // EXPECT: every rank goes on
        EXPECT_EQ(parts.encoding(k, 1), nullptr) << what << ": a part is not an encoding";
        parts.encode_together(comm, k, key);
        const AnyRle& want = whole.encode_now(k, key);
        // Shares by work (skewed to the far slices, one slice with all of it) instead of by count.
        std::vector<double> work(v.dims[k]);
        for (int x = 0; x < v.dims[k]; ++x) work[x] = double(x) * x;
        const AnyRle& by_work = weighted.encode_together(comm, k, key, &work);
        std::vector<double> spike(v.dims[k], 0.0);
        spike[v.dims[k] / 2] = 1;
        VolumeReplica one(comm, home);
        const AnyRle& by_spike = one.encode_together(comm, k, key, &spike);
        std::lock_guard<std::mutex> lock(m);
        expect_same<VoxelShaded>(by_work, want, what + " (shares by work)");
        expect_same<VoxelShaded>(by_spike, want, what + " (all work in one slice)");
        if (!parts.encoding(k, 1)) ADD_FAILURE() << what << ": not ready after encode_together";
        else expect_same<VoxelShaded>(*parts.encoding(k, 1), want, what + " (4 + rest)");
      }
      // A new classification: parts of 5 slices until ready, none of the old one kept; the
      // ranks' shares of each part by a skewed work (axes 1 and 2 grow into room reserved
      // from axis 0, encoded first).
      EncodingKey next{2, table.alpha, 0.3f, false, VoxelRegion{}};
      for (int k = 0; k < 3; ++k) {
        std::vector<double> skew(v.dims[k]);
        for (int x = 0; x < v.dims[k]; ++x) skew[x] = double(x) * x * x;
        int calls = 1;
        while (!parts.encode_some_together(comm, k, next, 5, &skew)) ++calls;
        EXPECT_EQ(calls, (v.dims[k] + 4) / 5);
        EXPECT_EQ(parts.encoding(k, 1), nullptr);
        const AnyRle& want = whole.encode_now(k, next);
        std::lock_guard<std::mutex> lock(m);
        if (!parts.encoding(k, 2)) ADD_FAILURE() << "not ready";
        else expect_same<VoxelUnshaded>(*parts.encoding(k, 2), want, "P=" + std::to_string(P) + " parts of 5");
      }
    });
  }
}

}  // namespace
}  // namespace sw
