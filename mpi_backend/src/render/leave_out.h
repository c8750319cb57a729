// leave_out.h: switches that turn the serial renderer's skips off, for the benchmark and the tests only.
//
// Every skip here is on in production (the defaults) and exact: turning one off
// does more work for the same image, bit for bit (render/leave_out_test.cpp), so
// bench_leave_out can measure what each skip saves (results/leave_out.md). No
// request field reaches these: the pool never turns a skip off.
#pragma once

namespace sw {

// LeaveOut Definition: true = the renderer leaves the work out (production).
struct LeaveOut {
  bool transparent_runs = true;       // false: the encoding keeps every voxel of the region (transparent ones as
                                      // zero samples), so compositing visits them all
  bool opaque_pixels = true;          // false: no pixel is ever marked opaque (early termination and the
                                      // opaque-pixel skip off, whatever ert_threshold says)
  bool unshaded_records = true;       // false: an unshaded transfer function still composites shaded records
                                      // (normals computed, identity shade table: diffuse 1, specular 0)
  bool grey_channels = true;          // false: a grey table composites 4 channels instead of 2
  bool cached_classification = true;  // false: every render classifies again (classes and table), as after a
                                      // transfer-function change
};

}  // namespace sw
