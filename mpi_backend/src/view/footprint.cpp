// footprint.cpp: convex hull of the projected box, clipped to the image (Sutherland-Hodgman), by area.
#include "view/footprint.h"

#include <algorithm>
#include <vector>

namespace sw {

namespace {

struct P2 {
  double x, y;
};

double cross(P2 o, P2 a, P2 b) { return (a.x - o.x) * (b.y - o.y) - (a.y - o.y) * (b.x - o.x); }

// Andrew's monotone chain: the hull counter-clockwise, without collinear points.
std::vector<P2> convex_hull(std::vector<P2> p) {
  std::sort(p.begin(), p.end(), [](P2 a, P2 b) { return a.x < b.x || (a.x == b.x && a.y < b.y); });
  std::vector<P2> h(2 * p.size());
  size_t k = 0;
  for (size_t i = 0; i < p.size(); ++i) {
    while (k >= 2 && cross(h[k - 2], h[k - 1], p[i]) <= 0) --k;
    h[k++] = p[i];
  }
  for (size_t i = p.size() - 1, t = k + 1; i-- > 0;) {
    while (k >= t && cross(h[k - 2], h[k - 1], p[i]) <= 0) --k;
    h[k++] = p[i];
  }
  h.resize(k > 1 ? k - 1 : k);
  return h;
}

// Keeps the part of `poly` where inside(p) holds; `cut` is where an edge crosses the line.
template <class In, class Cut>
std::vector<P2> clip(const std::vector<P2>& poly, In inside, Cut cut) {
  std::vector<P2> out;
  for (size_t i = 0; i < poly.size(); ++i) {
    const P2 a = poly[i], b = poly[(i + 1) % poly.size()];
    const bool ia = inside(a), ib = inside(b);
    if (ia) out.push_back(a);
    if (ia != ib) out.push_back(cut(a, b));
  }
  return out;
}

double area(const std::vector<P2>& p) {
  double s = 0;
  for (size_t i = 0; i < p.size(); ++i) s += cross({0, 0}, p[i], p[(i + 1) % p.size()]);
  return 0.5 * std::abs(s);
}

}  // namespace

double footprint_fraction(const View& view, std::array<int, 3> dims, Vec3 spacing) {
  const Affine3 m = image_from_voxel(view, dims, spacing);
  std::vector<P2> corners;
  for (int n = 0; n < 8; ++n) {
    const Vec3 v{n & 1 ? dims[0] - 0.5 : -0.5, n & 2 ? dims[1] - 0.5 : -0.5, n & 4 ? dims[2] - 0.5 : -0.5};
    const Vec3 p = m.apply(v);
    corners.push_back({p.x, p.y});
  }
  std::vector<P2> poly = convex_hull(corners);
  const double w = view.width, h = view.height;
  // One clip per side of the image rectangle [0, w] x [0, h].
  auto at_x = [](double x) {
    return [x](P2 a, P2 b) { return P2{x, a.y + (b.y - a.y) * (x - a.x) / (b.x - a.x)}; };
  };
  auto at_y = [](double y) {
    return [y](P2 a, P2 b) { return P2{a.x + (b.x - a.x) * (y - a.y) / (b.y - a.y), y}; };
  };
  poly = clip(poly, [](P2 p) { return p.x >= 0; }, at_x(0));
  poly = clip(poly, [w](P2 p) { return p.x <= w; }, at_x(w));
  poly = clip(poly, [](P2 p) { return p.y >= 0; }, at_y(0));
  poly = clip(poly, [h](P2 p) { return p.y <= h; }, at_y(h));
  return poly.size() < 3 ? 0.0 : std::clamp(area(poly) / (w * h), 0.0, 1.0);
}

}  // namespace sw
