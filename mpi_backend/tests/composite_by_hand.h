// The serial pipeline by hand up to the intermediate image: quantize, classify, factorize, encode,
// build the frame tables and composite every slice. For tests that set an input the Renderer does not
// take (their own normal codes) or an option it does not expose (CompositeStats::direct_rows).
#pragma once

#include <vector>

#include "render/classification.h"
#include "render/rle.h"
#include "render/slice_compositing.h"
#include "view/factorization.h"
#include "view/view.h"
#include "render/volume.h"

namespace sw::test {

struct ComposedByHand {
  ViewFactorization f;
  IntermediateImage inter;
  CompositeStats stats;
};

// Shaded records with the given normal codes; `stats.direct_rows` as given (-1: the compositor's choice),
// `stats.direct_pairs` too.
inline ComposedByHand composite_by_hand(const Volume& vol, const TransferFunction& tf, const View& view,
                                        const std::vector<uint16_t>& normals, float min_opacity, float ert,
                                        int direct_rows = -1, bool direct_pairs = true) {
  const ClassQuantizer q = make_quantizer(vol, tf, 0);
  const std::vector<uint16_t> classes = quantize_volume(vol, q);
  const ClassificationTable table = build_classification_table(tf, vol, q, true);
  ComposedByHand out;
  out.f = factorize(image_from_voxel(view, vol.dims, vol.spacing), vol.dims, vol.spacing);
  EncodeInput in;
  in.classes = classes.data();
  in.normals = normals.data();
  in.dims = vol.dims;
  in.alpha = &table.alpha;
  in.min_opacity = min_opacity;
  in.axis_k = out.f.axis_k;
  FrameTables frame;
  build_frame_tables(table, out.f.sample_length, view.world_from_volume_rotation(), &frame);
  out.inter.reset(0, 0, out.f.inter_width, out.f.inter_height, table.grey ? 2 : 4);
  out.stats.direct_rows = direct_rows;
  out.stats.direct_pairs = direct_pairs;
  composite_slices(encode_rle<VoxelShaded>(in), out.f, frame, ert, 0, out.f.nk, out.inter, &out.stats);
  return out;
}

}  // namespace sw::test
