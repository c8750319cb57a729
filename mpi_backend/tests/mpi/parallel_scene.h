// parallel_scene.h: one frame rendered by P ranks (module render + compositing), for the tests (header only).
//
// Used by src/composite/compositor_test.cpp (loopback ranks) and by
// tests/mpi/mpi_comm_check.cpp (real MPI ranks). The classes, normals and
// tables come from the serial renderer's own functions, so the parallel image
// can be compared with Renderer::render bit for bit.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstring>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "comm/communicator.h"
#include "composite/compositor.h"
#include "partition/column_cost.h"
#include "partition/partition.h"
#include "render/classification.h"
#include "engine/module_render.h"
#include "render/renderer.h"
#include "view/view.h"

namespace sw::test {

// Scene Definition: a classified volume and transfer function, shared read-only by the ranks.
struct Scene {
  std::shared_ptr<const Volume> volume;  // the voxels
  TransferFunction tf;                   // the classification
  bool shaded = false;                   // gradient shading on
  ClassQuantizer quantizer;              // scalar -> class (the renderer's)
  std::vector<uint16_t> classes;         // class per voxel
  std::vector<uint16_t> normals;         // normal code per voxel (shaded only)
  ClassificationTable table;             // class -> opacity, colour
  CostProjections cost;                  // non-transparent voxels, for the balanced methods

  Scene(std::shared_ptr<const Volume> v, const TransferFunction& t) : volume(std::move(v)), tf(t) {
    shaded = tf.shading.enabled;
    quantizer = make_quantizer(*volume);
    classes = quantize_volume(*volume, quantizer);
    if (shaded) normals = compute_normals(*volume);
    table = build_classification_table(tf, *volume, quantizer, shaded);
    std::vector<uint8_t> mask(classes.size());
    for (size_t n = 0; n < mask.size(); ++n) mask[n] = table.alpha[classes[n]] > 0;
    cost = cost_projections(mask, volume->dims);
  }

  ModuleVoxels voxels() const {
    ModuleVoxels mv;
    mv.classes = classes.data();
    mv.normals = normals.empty() ? nullptr : normals.data();
    mv.dims = volume->dims;
    return mv;
  }
};

// The per-view inputs every rank shares.
struct Frame {
  View view;                   // camera
  ViewFactorization f;         // its factorization
  FrameTables tables;          // per-view tables
  Partition partition;         // the method's modules
};

inline Frame make_frame(const Scene& s, const View& view, const std::string& method, int P,
                        std::optional<Grid> grid = std::nullopt) {
  Frame fr;
  fr.view = view;
  fr.f = factorize(image_from_voxel(view, s.volume->dims, s.volume->spacing), s.volume->dims, s.volume->spacing);
  build_frame_tables(s.table, fr.f.sample_length, view.world_from_volume_rotation(), &fr.tables);
  PartitionOptions o;
  o.ranks = P;
  o.cost = &s.cost;
  o.grid = grid;
  fr.partition = make_partition(method, fr.f, o);
  return fr;
}

// RankState Definition: what one rank keeps across frames.
struct RankState {
  ModuleRenderer renderer;     // encoding cache
  IntermediateImage partial;   // this rank's partial intermediate image
  CompositeContext ctx;        // compositing buffers and outputs
  ModuleRenderStats render_stats;
};

// Renders this rank's module of the frame (exact options: no ERT, no opacity threshold unless given).
inline void render_module_of(Communicator& comm, const Scene& s, const Frame& fr, RankState& st,
                             ModuleRenderOptions opt = {}) {
  opt.shading = s.shaded;
  st.renderer.render(fr.f, fr.partition, comm.rank(), s.voxels(), s.table, 1, fr.tables, opt, st.partial,
                     &st.render_stats);
}

// Composites the rendered partial images with a strategy; the image lands in st.ctx.image on rank 0.
inline void composite_with(Communicator& comm, const Frame& fr, const CompositeStrategy& strategy, RankState& st) {
  st.ctx.comm = &comm;
  st.ctx.partition = &fr.partition;
  st.ctx.f = &fr.f;
  st.ctx.partial = &st.partial;
  st.ctx.width = fr.view.width;
  st.ctx.height = fr.view.height;
  strategy(st.ctx);
}

// The serial renderer's image of the scene, with the same exact options.
inline Image serial_image(const Scene& s, const View& view, RenderOptions opt = {}) {
  Renderer r(s.volume);
  r.set_transfer_function(s.tf);
  opt.shading = s.shaded;
  return r.render(view, opt);
}

// Largest |a - b| over every channel; +inf when the sizes differ.
inline double max_abs_diff(const Image& a, const Image& b) {
  if (a.width != b.width || a.height != b.height) return INFINITY;
  double m = 0;
  for (size_t n = 0; n < a.rgba.size(); ++n) m = std::max(m, double(std::fabs(a.rgba[n] - b.rgba[n])));
  return m;
}

// Every channel equal (== on floats: +0 and -0 agree).
inline bool bit_equal(const Image& a, const Image& b) {
  if (a.width != b.width || a.height != b.height) return false;
  for (size_t n = 0; n < a.rgba.size(); ++n)
    if (!(a.rgba[n] == b.rgba[n])) return false;
  return true;
}

// True when the method's images are the serial renderer's bit for bit: disjoint
// strips (merge), and grid columns of a single slab.
inline bool merges_exactly(const Partition& p) {
  return p.compositing == Compositing::merge || (p.compositing == Compositing::over_then_merge && p.grid.rows == 1);
}

}  // namespace sw::test
