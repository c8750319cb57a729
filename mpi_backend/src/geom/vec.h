// vec.h: small fixed-size vectors and matrices (double precision) for the view geometry.
//
// Geometry is done in double so that view factorization, partition cuts and
// tie-breaking at 45 degrees are deterministic and far from float round-off;
// only the per-voxel hot loops run in float.
#pragma once

#include <array>
#include <cmath>

namespace sw {

// Vec3 Definition
struct Vec3 {
  double x = 0, y = 0, z = 0;  // components, unit depends on the space

  constexpr double operator[](int a) const { return a == 0 ? x : (a == 1 ? y : z); }
  double& operator[](int a) { return a == 0 ? x : (a == 1 ? y : z); }
};

constexpr Vec3 operator+(Vec3 a, Vec3 b) { return {a.x + b.x, a.y + b.y, a.z + b.z}; }
constexpr Vec3 operator-(Vec3 a, Vec3 b) { return {a.x - b.x, a.y - b.y, a.z - b.z}; }
constexpr Vec3 operator*(double s, Vec3 a) { return {s * a.x, s * a.y, s * a.z}; }
constexpr double dot(Vec3 a, Vec3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
constexpr Vec3 cross(Vec3 a, Vec3 b) {
  return {a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x};
}
inline double length(Vec3 a) { return std::sqrt(dot(a, a)); }
inline Vec3 normalize(Vec3 a) {
  double l = length(a);
  return l > 0 ? (1.0 / l) * a : Vec3{0, 0, 0};
}

// Mat3 Definition: row-major 3x3, m[r][c]
struct Mat3 {
  std::array<std::array<double, 3>, 3> m{{{1, 0, 0}, {0, 1, 0}, {0, 0, 1}}};

  static Mat3 identity() { return Mat3{}; }
  static Mat3 diagonal(Vec3 d) {
    Mat3 r;
    r.m = {{{d.x, 0, 0}, {0, d.y, 0}, {0, 0, d.z}}};
    return r;
  }
  Vec3 row(int r) const { return {m[r][0], m[r][1], m[r][2]}; }
  Vec3 col(int c) const { return {m[0][c], m[1][c], m[2][c]}; }
};

inline Vec3 operator*(const Mat3& a, Vec3 v) { return {dot(a.row(0), v), dot(a.row(1), v), dot(a.row(2), v)}; }
inline Mat3 operator*(const Mat3& a, const Mat3& b) {
  Mat3 r;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) r.m[i][j] = a.m[i][0] * b.m[0][j] + a.m[i][1] * b.m[1][j] + a.m[i][2] * b.m[2][j];
  return r;
}
inline Mat3 transpose(const Mat3& a) {
  Mat3 r;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) r.m[i][j] = a.m[j][i];
  return r;
}
inline double determinant(const Mat3& a) { return dot(a.row(0), cross(a.row(1), a.row(2))); }

// Right-hand rotations about the world axes, angle in degrees. Multiples of 90
// degrees are snapped to exact 0/+-1 so that axis-aligned views stay exact.
inline void sin_cos_degrees(double deg, double* s, double* c) {
  double q = deg / 90.0;
  if (q == std::nearbyint(q)) {
    long n = ((static_cast<long>(std::nearbyint(q)) % 4) + 4) % 4;
    static constexpr double kS[4] = {0, 1, 0, -1}, kC[4] = {1, 0, -1, 0};
    *s = kS[n];
    *c = kC[n];
    return;
  }
  double r = deg * (M_PI / 180.0);
  *s = std::sin(r);
  *c = std::cos(r);
}
inline Mat3 rotation_x(double deg) {
  double s, c;
  sin_cos_degrees(deg, &s, &c);
  Mat3 r;
  r.m = {{{1, 0, 0}, {0, c, -s}, {0, s, c}}};
  return r;
}
inline Mat3 rotation_y(double deg) {
  double s, c;
  sin_cos_degrees(deg, &s, &c);
  Mat3 r;
  r.m = {{{c, 0, s}, {0, 1, 0}, {-s, 0, c}}};
  return r;
}
inline Mat3 rotation_z(double deg) {
  double s, c;
  sin_cos_degrees(deg, &s, &c);
  Mat3 r;
  r.m = {{{c, -s, 0}, {s, c, 0}, {0, 0, 1}}};
  return r;
}

// Affine3 Definition: y = linear * x + offset (a 3x4 matrix)
struct Affine3 {
  Mat3 linear;  // 3x3 part
  Vec3 offset;  // translation
  Vec3 apply(Vec3 p) const { return linear * p + offset; }
};

// Affine2 Definition: 2D affine map [a b; c d] * (u, v) + (e, f)
struct Affine2 {
  double a = 1, b = 0, c = 0, d = 1;  // linear part, row-major
  double e = 0, f = 0;                // translation
  void apply(double u, double v, double* x, double* y) const {
    *x = a * u + b * v + e;
    *y = c * u + d * v + f;
  }
  Affine2 inverse() const {
    double det = a * d - b * c;  // never 0 for a factorized view (see view_factorization.cpp)
    Affine2 r;
    r.a = d / det;
    r.b = -b / det;
    r.c = -c / det;
    r.d = a / det;
    r.e = -(r.a * e + r.b * f);
    r.f = -(r.c * e + r.d * f);
    return r;
  }
};

}  // namespace sw
