// renderer.cpp: the serial shear-warp pipeline with its caches.
#include "render/renderer.h"

#include <chrono>
#include <limits>
#include <variant>

#include "render/interpolated_slices.h"
#include "render/slice_compositing.h"
#include "render/rle.h"
#include "render/warp.h"

namespace sw {

namespace {
double ms_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}
}  // namespace

class RendererImpl {
 public:
  explicit RendererImpl(std::shared_ptr<const Volume> v) : volume(std::move(v)) {
    tf = preset("linear-grey");
  }

  std::shared_ptr<const Volume> volume;   // resident volume
  std::unique_ptr<Renderer> interpolated;  // the volume with interpolated slices (RenderOptions::slice_samples)
  int interpolated_samples = 1;            // its samples per voxel slice (1: none built)
  TransferFunction tf;                     // current transfer function
  bool tf_dirty = true;                    // table must be rebuilt
  ClassQuantizer quantizer;                // scalar -> class
  double gradient_max = -1;                // largest gradient magnitude (computed when gradient opacity is first used)
  std::vector<uint16_t> classes;           // class per voxel (built once)
  std::vector<uint16_t> normals;           // normal code per voxel (built when shading is first used)
  std::vector<float> magnitudes;           // gradient magnitude per voxel (built for the first post-classified
                                           // shaded encoding; from normals_source as the normals)
  // An interpolated-slice volume's normals come from the voxel volume it was interpolated from: its gradients
  // interpolated (interpolated_normals), not the interpolated volume's own differences (interpolated_slices.h).
  std::shared_ptr<const Volume> normals_source;  // that voxel volume (null: compute_normals of `volume`)
  int normals_samples = 1;                 // its samples per voxel slice
  ClassificationTable table;               // classes -> opacity, colour
  bool table_shaded = false;               // table built with shading on
  uint64_t table_version = 0;              // bumped whenever the table changes

  // One cached encoding per principal axis.
  struct CachedRle {
    uint64_t version = ~0ull;              // table_version it was built for
    float min_opacity = -1;                // transparency threshold it was built with
    BlendMode blend = BlendMode::composite;  // which voxels it keeps (blend_visibility)
    bool post = false;                     // post-classified (post_visibility)
    std::variant<std::monostate, RleVolume<VoxelUnshaded>, RleVolume<VoxelShaded>> rle;
    std::vector<float> magnitudes;         // post, shaded records: encoding_magnitudes (composite_slices_post)
    PostRecords records;                   // post: post_records (the gradients too for shaded records), for
                                           // the 8-pixel rows
  };
  CachedRle rle_cache[3];
  FrameTables frame;                       // per-view tables (buffers reused)
  PostTables post_tables;                  // per-view post-classification tables (buffers reused)
  IntermediateImage inter;                 // intermediate image (buffers reused)
  RowSpans inter_dirty;                    // where `inter` may hold non-zero pixels (zero elsewhere)
  IntermediateImage classified;            // projection modes: the intermediate image's colours

  // shaded_records: normals are needed (shading on, or LeaveOut::unshaded_records off).
  void ensure_classified(bool shaded, bool shaded_records, const RenderOptions& opt, RenderStats* st) {
    auto t0 = std::chrono::steady_clock::now();
    if (!opt.leave_out.cached_classification) {  // as after a TF change: classes and table again
      tf_dirty = true;
      classes.clear();
    }
    VoxelRegion region(volume->dims, volume->spacing, opt.crop, opt.clip_planes);
    if (!(region == table.region)) {  // a new crop or clip: the encodings only
      table.region = std::move(region);
      ++table_version;
    }
    if (tf_dirty || classes.empty()) {
      // Classes depend on the TF only where they are placed for it (classification.h).
      if (!tf.gradient_opacity.empty() && gradient_max < 0)
        gradient_max = max_gradient_slab(*volume, 0, volume->dims[2], 0, volume->dims[2]);
      ClassQuantizer q = make_quantizer(*volume, tf, gradient_max);
      if (classes.empty() || !(q == quantizer)) {
        quantizer = std::move(q);
        classes = quantize_volume(*volume, quantizer);
      }
    }
    if (shaded_records && normals.empty())
      normals = normals_source ? interpolated_normals(*normals_source, normals_samples) : compute_normals(*volume);
    if (tf_dirty || table_shaded != shaded) {
      VoxelRegion region = std::move(table.region);
      table = build_classification_table(tf, *volume, quantizer, shaded);
      table.region = std::move(region);
      table_shaded = shaded;
      tf_dirty = false;
      ++table_version;
      st->classify_ms = ms_since(t0);
    }
  }

  template <class Voxel>
  const RleVolume<Voxel>& ensure_encoded(int axis, float min_opacity, BlendMode blend, bool post, RenderStats* st) {
    CachedRle& c = rle_cache[axis];
    if (c.version != table_version || c.min_opacity != min_opacity || c.blend != blend || c.post != post ||
        !std::holds_alternative<RleVolume<Voxel>>(c.rle)) {
      auto t0 = std::chrono::steady_clock::now();
      const VoxelVisibility visible =
          post ? post_visibility(table, min_opacity) : blend_visibility(blend, table, min_opacity);
      EncodeInput in;
      in.classes = classes.data();
      in.normals = normals.empty() ? nullptr : normals.data();
      in.dims = volume->dims;
      in.alpha = &visible.alpha;
      in.min_opacity = visible.min_opacity;
      in.keep_footprint = visible.keep_footprint;
      in.axis_k = axis;
      in.region = &table.region;
      c.rle = encode_rle<Voxel>(in);
      c.magnitudes.clear();
      c.records = {};
      if (post) {
        const RleVolume<Voxel>& rle = std::get<RleVolume<Voxel>>(c.rle);
        if constexpr (std::is_same_v<Voxel, VoxelShaded>) {
          if (magnitudes.empty())
            magnitudes = normals_source ? interpolated_gradient_magnitudes(*normals_source, normals_samples)
                                        : gradient_magnitudes(*volume);
          c.magnitudes = encoding_magnitudes(rle, magnitudes);
        }
        c.records = post_records(rle, table, c.magnitudes.empty() ? nullptr : c.magnitudes.data());
      }
      c.version = table_version;
      c.min_opacity = min_opacity;
      c.blend = blend;
      c.post = post;
      st->encode_ms = ms_since(t0);
    }
    return std::get<RleVolume<Voxel>>(c.rle);
  }

  Image render(const View& view, const RenderOptions& opt, RenderStats* st) {
    validate_view(view);
    const Volume& vol = *volume;
    const bool shaded = !is_projection(opt.blend) && opt.shading.value_or(tf.shading.enabled);
    const bool shaded_records = shaded || (!is_projection(opt.blend) && !opt.leave_out.unshaded_records);
    ensure_classified(shaded, shaded_records, opt, st);
    const ViewFactorization f = factorize(image_from_voxel(view, vol.dims, vol.spacing), vol.dims, vol.spacing);
    st->principal_axis = f.axis_k;
    st->inter_width = f.inter_width;
    st->inter_height = f.inter_height;

    auto t0 = std::chrono::steady_clock::now();
    const bool projection = is_projection(opt.blend);
    if (projection) build_projection_tables(opt.blend, table, &frame);
    else build_frame_tables(table, f.sample_length, view.world_from_volume_rotation(), &frame);
    // LeaveOut switches (leave_out.h), off in production: each does more work for the same image.
    if (shaded_records && !shaded) {  // identity shading: lit = e * 1 + alpha * 0 = e
      frame.shade.resize(2 * (kNormalCount + 1));
      for (size_t n = 0; n < frame.shade.size(); n += 2) frame.shade[n] = 1.0f, frame.shade[n + 1] = 0.0f;
    }
    const bool two_channels = projection || (table.grey && opt.leave_out.grey_channels);
    const bool post = opt.classification == Classification::post && post_classification_applies(table, opt.blend);
    // The composite (pre- or post-classified) says which pixels it wrote (CompositeStats::written): the
    // next frame clears only those, and the warp reads only those.
    const bool tracked = !projection;
    inter.reset_zero_outside(0, 0, f.inter_width, f.inter_height, two_channels ? 2 : 4, inter_dirty);
    if (tracked) inter_dirty.none(inter.height);
    else inter_dirty.all(inter.height, inter.width);
    const float ert = opt.leave_out.opaque_pixels ? blend_ert(opt.blend, opt.ert_threshold, int(table.alpha.size()))
                                                  : std::numeric_limits<float>::infinity();
    // Without the transparent-run skip every voxel is kept (alpha > -1); exact at min_opacity 0.
    const float keep_above = opt.leave_out.transparent_runs ? opt.min_opacity : -1.0f;
    CompositeStats cs;
    if (tracked) cs.written = &inter_dirty;
    auto count = [st](const auto& rle) -> decltype(rle) {
      st->rle_voxels = rle.voxels.size();
      st->rle_bytes = rle.bytes();
      return rle;
    };
    if (post) build_post_tables(table, frame, opt.min_opacity, inter.channels, &post_tables);
    if (shaded_records && post) {
      const RleVolume<VoxelShaded>& rle = count(ensure_encoded<VoxelShaded>(f.axis_k, keep_above, opt.blend, true, st));
      const CachedRle& c = rle_cache[f.axis_k];
      composite_slices_post(rle, f, post_tables, ert, 0, f.nk, inter, &cs, c.magnitudes.data(), &c.records);
    } else if (post) {
      const RleVolume<VoxelUnshaded>& rle =
          count(ensure_encoded<VoxelUnshaded>(f.axis_k, keep_above, opt.blend, true, st));
      composite_slices_post(rle, f, post_tables, ert, 0, f.nk, inter, &cs, nullptr, &rle_cache[f.axis_k].records);
    }
    else if (shaded_records)
      composite_slices(count(ensure_encoded<VoxelShaded>(f.axis_k, keep_above, opt.blend, false, st)), f, frame, ert,
                       0, f.nk, inter, &cs);
    else
      composite_slices(count(ensure_encoded<VoxelUnshaded>(f.axis_k, keep_above, opt.blend, false, st)), f, frame,
                       ert, 0, f.nk, inter, &cs, opt.blend);
    st->channels = inter.channels;
    if (projection) classify_projection(Projection{opt.blend, &table, opt.min_opacity}, inter, &classified);
    st->composite_ms = ms_since(t0) - st->encode_ms;
    st->voxels_composited = cs.voxels_composited;
    st->pixels_skipped_opaque = cs.opaque_skipped;

    t0 = std::chrono::steady_clock::now();
    Image out(view.width, view.height, Image::Uninitialized{});  // every pixel written by the warp
    warp_whole_image(projection ? classified : inter, f, out, tracked ? &inter_dirty : nullptr);
    if (opt.background) composite_over_background(out, *opt.background);
    st->warp_ms = ms_since(t0);
    return out;
  }
};

Renderer::Renderer(std::shared_ptr<const Volume> volume) : impl_(std::make_unique<RendererImpl>(std::move(volume))) {}
Renderer::~Renderer() = default;
Renderer::Renderer(Renderer&&) noexcept = default;
Renderer& Renderer::operator=(Renderer&&) noexcept = default;

void Renderer::set_transfer_function(const TransferFunction& tf) {
  if (transfer_function_to_json(tf) == transfer_function_to_json(impl_->tf)) return;
  impl_->tf = tf;
  impl_->tf_dirty = true;
}
const TransferFunction& Renderer::transfer_function() const { return impl_->tf; }
const Volume& Renderer::volume() const { return *impl_->volume; }

Image Renderer::render(const View& view, const RenderOptions& options, RenderStats* stats) {
  const int samples = effective_slice_samples(impl_->volume->spacing, options.slice_samples);
  if (samples > 1) {  // the volume with interpolated slices: a renderer of its own, kept with its caches
    if (impl_->interpolated_samples != samples) {
      impl_->interpolated = std::make_unique<Renderer>(
          std::make_shared<const Volume>(interpolate_slices(*impl_->volume, samples)));
      impl_->interpolated->impl_->normals_source = impl_->volume;
      impl_->interpolated->impl_->normals_samples = samples;
      impl_->interpolated_samples = samples;
    }
    impl_->interpolated->set_transfer_function(impl_->tf);
    RenderOptions voxel_slices = options;
    voxel_slices.slice_samples = 1;
    return impl_->interpolated->render(view, voxel_slices, stats);
  }
  RenderStats local;
  Image img = impl_->render(view, options, &local);
  if (stats) *stats = local;
  return img;
}

}  // namespace sw
