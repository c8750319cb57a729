// partition.h: the partition interface: which voxels, intermediate pixels and final pixels each rank owns.
//
// A partition splits one view's work among P ranks (Lin, Yang & Chung, sec. 2-4):
//   slice        contiguous slabs of slices; partial images overlap fully; binary-swap compositing
//   volume       object-space blocks along the cut axis; partial images overlap near the cuts; `over`
//   sheared      equal-width strips of the intermediate image; disjoint; unequal voxel counts; merge
//   1d           strips of equal voxel count (Eqs. 1-8); disjoint; merge
//   2d           Ph strips by the 1-D scheme, each cut into Pv slabs of equal voxel count (Eqs. 14-21);
//                `over` inside a strip, then merge
//   1d-balanced, 2d-balanced
//                as 1d / 2d, with cuts placed by the predicted render time (time_cost.h: per-line and per-run
//                costs, samples after early termination) instead of the raw voxel count
// Every method is a function with the one signature below, chosen by name in select.cpp.
//
// Geometry is pure: no MPI, no voxels. It builds on the ViewFactorization
// (view/factorization.h) and reproduces the serial renderer's footprint exactly:
//   - compositing: slice k with o = offset(k), io = floor(o), fo = o - io; intermediate
//     pixel u samples voxels u-io-1 (weight fo) and u-io (weight 1-fo); likewise v, j;
//   - warp: final pixel (c, r) reads intermediate pixels floor(u), floor(u)+1 at
//     (u, v) = image_from_intermediate.inverse()(c+0.5, r+0.5); likewise v.
// Cut axis: u (strips of intermediate columns, cut through the voxel lines i) or
// v (strips of rows, whole voxel scanlines j); the "line" index below is i or j.
// Ownership rule (no halo), used everywhere: voxel line l of slice k belongs to
// the strip containing intermediate column (or row) l + io(k), io(k) = floor(offset(k)).
// See docs/partition.md for the rules, the compositing order and the corrected formulas.
#pragma once

#include <climits>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "view/factorization.h"

namespace sw {

struct CostProjections;  // column_cost.h
struct ViewWork;        // view_work.h

// Range Definition: half-open integer interval [lo, hi)
struct Range {
  int lo = 0, hi = 0;  // first index, one past the last

  int size() const { return hi > lo ? hi - lo : 0; }
  bool empty() const { return hi <= lo; }
  bool contains(int x) const { return x >= lo && x < hi; }
  bool operator==(const Range& o) const { return lo == o.lo && hi == o.hi; }
  bool operator!=(const Range& o) const { return !(*this == o); }
};

inline Range intersect(Range a, Range b) {
  Range r{a.lo > b.lo ? a.lo : b.lo, a.hi < b.hi ? a.hi : b.hi};
  return r.empty() ? Range{r.lo, r.lo} : r;
}

// Intermediate-image axis along which strips are cut.
enum class CutAxis { u, v };
const char* cut_axis_name(CutAxis a);  // "u" | "v"

// How the partial images are combined into the final image.
enum class Compositing {
  merge,            // disjoint partial final images, gathered
  over,             // overlapping partial intermediate images, `over` in the modules' front-to-back order
  binary_swap,      // full-size partial intermediate images, binary-swap compositing (Ma et al.)
  over_then_merge,  // `over` inside each grid column (front to back), then merge the columns
};
const char* compositing_name(Compositing c);

// The paper's three 1-D cases, chosen by tan(theta) against 2/P (2/Ph for 2d).
enum class PartitionCase {
  none,     // method without cases (slice, volume, sheared)
  steep,    // Case 1: tan(theta) > 2/P, triangles at both ends (Eqs. 1-4, 14-17)
  exact,    // Case 2: tan(theta) = 2/P, the triangles fill one strip each (Eqs. 5-6, 18-19)
  shallow,  // Case 3: tan(theta) < 2/P, trapezoids at both ends (Eqs. 7-8, 20-21)
};
const char* partition_case_name(PartitionCase c);  // "none" | "case1" | "case2" | "case3"

// Processor grid Pv x Ph: Pv slabs (rows, along k) times Ph strips (columns, along the cut axis).
struct Grid {
  int rows = 1;  // Pv
  int cols = 1;  // Ph
};

// Module Definition: one rank's share of one view.
struct Module {
  int rank = 0;                    // rank that renders this module, 0..P-1
  int row = 0, col = 0;            // grid position: row = slab index (increasing k), col = strip index
  Range slices;                    // slices k in [lo, hi) this module is assigned (its slab)
  std::vector<Range> needed;       // per slice k in `slices` (index k - slices.lo): voxel lines read, halo included
  std::vector<Range> owned;        // per slice: voxel lines owned (counted), no halo; disjoint across modules
  Range region_u, region_v;        // intermediate-image pixels this module computes (bounding rectangle)
  Range strip;                     // intermediate columns/rows [U0, U1) along the cut axis whose final pixels the
                                   // module (merge) or its column (2d) owns; the final tile for over/binary_swap
  int final_lo = 0, final_hi = 0;  // owned final pixels: floor(u or v) of the pixel centre in [final_lo, final_hi);
                                   // INT_MIN / INT_MAX at the outer ends so the strips tile the whole plane
  bool owns_final = false;         // this rank holds the strip's final pixels after compositing
  int64_t voxel_count = 0;         // voxels owned: sum over slices of owned lines * voxels per line
  int64_t nontransparent_count = 0;// non-transparent voxels owned (= voxel_count without a cost field)
  bool empty = true;               // reads no voxel and computes no pixel: costs nothing
  int front_to_back_order = 0;     // position in `over` order along every ray (within its grid column for 2d)

  // Voxel lines read / owned in slice k (empty outside `slices`).
  Range needed_at(int k) const { return slices.contains(k) ? needed[k - slices.lo] : Range{}; }
  Range owned_at(int k) const { return slices.contains(k) ? owned[k - slices.lo] : Range{}; }
};

// Partition Definition: the modules of one view for one method.
struct Partition {
  std::string method;                      // method name, as given to make_partition
  PartitionCase pcase = PartitionCase::none; // the paper's case (1d / 2d families)
  double tan_theta = 0;                    // |shear| along the cut axis
  CutAxis cut_axis = CutAxis::v;           // axis the strips are cut along
  Grid grid;                               // Pv x Ph (slice: P x 1; volume, sheared, 1d: 1 x P)
  Compositing compositing = Compositing::merge;  // how the partial images combine
  int n_cut = 0;                           // voxel lines along the cut axis (ni for u, nj for v)
  int n_other = 0;                         // voxels per line (nj for u, ni for v)
  int nk = 0;                              // slices
  int extent = 0;                          // intermediate image size along the cut axis (pixels)
  int other_extent = 0;                    // intermediate image size across it (pixels)
  std::vector<Module> modules;             // indexed by rank

  int ranks() const { return static_cast<int>(modules.size()); }
};

// The voxel record a frame's renderer fetches per sample (render/slice_compositing.cpp): a grey unshaded one is
// one table entry into 2-float pixels; colour or shading takes gathers, a lighting term and 4-float pixels. The
// balanced methods' time model (time_cost.h) has its constants for each.
enum class SampleKind { grey_unshaded, colour_or_shaded };

// Inputs shared by every method.
struct PartitionOptions {
  int ranks = 1;                           // P >= 1
  std::optional<Grid> grid;                // Pv x Ph for 2d methods (Pv * Ph == P); default: paper step 2
  std::optional<CutAxis> cut_axis;         // default: the axis with the larger |shear| (tie -> v)
  const CostProjections* cost = nullptr;   // non-transparent voxel counts; null = every voxel counts
  std::vector<double> strip_shares;        // 1d-balanced: fraction of the cost strip p should take (P values
                                           // summing to 1), e.g. from measured rank speeds; empty = equal
  const ViewWork* work = nullptr;          // balanced methods: the view's runs and composited samples per line
                                           // (view_work.h); null = every non-transparent voxel composited
  bool time_model = true;                  // balanced methods: cut on the predicted time (time_cost.h);
                                           // false = on the non-transparent count (with strip_shares)
  SampleKind samples = SampleKind::colour_or_shaded;  // balanced methods' time model: the frame's voxel record
};

// The one signature every method implements (one per file).
using PartitionFn = Partition (*)(const ViewFactorization& f, const PartitionOptions& options);

// PartitionMethod Definition: a method chosen by name (select.cpp).
struct PartitionMethod {
  std::string name;        // one of partition_method_names()
  PartitionFn build = nullptr;  // the method

  // Throws std::invalid_argument listing the valid names for an unknown name.
  static PartitionMethod create(const std::string& name);
  Partition operator()(const ViewFactorization& f, const PartitionOptions& options) const;
};

// The method registry (select.cpp): every method's name in the one C++ list of them.
std::vector<std::string> partition_method_names();
// The name a request gives to let the engine pick the method for its rank count (engine.cpp auto_method).
extern const char* const kAutoMethod;  // "auto"
// What a request's "method" may be: partition_method_names() then kAutoMethod (the schema's enum "method").
std::vector<std::string> partition_method_choices();
// PartitionMethod::create(name)(f, options). Throws std::invalid_argument for bad
// names, P < 1, or a grid whose product is not P.
Partition make_partition(const std::string& method, const ViewFactorization& f, const PartitionOptions& options);

// Default cut axis of a view: larger |shear| (exact tie -> v).
CutAxis default_cut_axis(const ViewFactorization& f);

// Index of the module whose final pixels include final pixel (c, r), or -1 for
// none (cannot happen for a valid partition). Uses exactly the warp's (u, v).
int final_owner(const Partition& p, const ViewFactorization& f, int c, int r);

}  // namespace sw
