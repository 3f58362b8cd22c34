#include "datasets/kitti_generator.h"

#include <fmt/format.h>
#include <torch/torch.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <mutex>
#include <thread>
#include <vector>

#include "datasets/kitti_dataset.h"
#include "src/core/check.h"
#include "src/core/constants.h"
#include "src/core/parallel.h"
#include "src/core/portable_rng.h"
#include "src/core/rng.h"

namespace dnd::datasets {
namespace {

namespace fs = std::filesystem;

constexpr int kOctaves = 4;
constexpr double kFogDistance = 70.0;           // m, e-folding distance of the fog
constexpr double kPostLookahead = 150.0;        // m of path simulated past the last frame, for posts ahead
constexpr double kMinPostDepth = 0.3;           // m, posts nearer than this to the image plane are not drawn
constexpr float kHorizon[3] = {196, 206, 222};  // sky colour at the horizon, also the fog colour
constexpr float kZenith[3] = {62, 110, 196};

using Rng = PortableRng;

// A lattice value in [0, 1) per integer cell and salt.
inline float lattice(int64_t ix, int64_t iy, uint32_t salt) {
  uint32_t h = static_cast<uint32_t>(ix) * 0x8da6b343u ^ static_cast<uint32_t>(iy) * 0xd8163841u ^ salt;
  h ^= h >> 16;
  h *= 0x7feb352du;
  h ^= h >> 15;
  h *= 0x846ca68bu;
  h ^= h >> 16;
  return static_cast<float>(h >> 8) * (1.0f / 16777216.0f);
}

// Smoothly interpolated value noise at (x, y) in cell units, in [0, 1).
inline float value_noise(double x, double y, uint32_t salt) {
  const double fx = std::floor(x), fy = std::floor(y);
  const int64_t ix = static_cast<int64_t>(fx), iy = static_cast<int64_t>(fy);
  float tx = static_cast<float>(x - fx), ty = static_cast<float>(y - fy);
  tx = tx * tx * (3.0f - 2.0f * tx);
  ty = ty * ty * (3.0f - 2.0f * ty);
  const float a = lattice(ix, iy, salt), b = lattice(ix + 1, iy, salt);
  const float c = lattice(ix, iy + 1, salt), d = lattice(ix + 1, iy + 1, salt);
  return (a + (b - a) * tx) + ((c + (d - c) * tx) - (a + (b - a) * tx)) * ty;
}

struct Pose2 {
  double x = 0, y = 0, theta = 0;
};

struct Post {
  double x, y;
  float colour[3];
};

// The path (one pose per frame, plus kPostLookahead metres more for the posts) from the two
// Ornstein-Uhlenbeck processes, Euler-integrated.
std::vector<Pose2> simulate_path(const KittiGeneratorConfig& c, Rng& rng, int64_t frames) {
  const double a_v = std::exp(-c.dt / c.speed_time), a_w = std::exp(-c.dt / c.turn_rate_time);
  double v = c.speed_mean + c.speed_std * rng.normal();  // started from the stationary distribution
  double w = c.turn_rate_std * rng.normal();
  std::vector<Pose2> path;
  Pose2 p;
  double extra = 0;
  const int64_t cap = frames + 1000000;
  for (int64_t i = 0; i < cap && (i < frames || extra < kPostLookahead); ++i) {
    path.push_back(p);
    const double speed = std::max(v, c.speed_min);
    p.x += speed * c.dt * std::cos(p.theta);
    p.y += speed * c.dt * std::sin(p.theta);
    p.theta += w * c.dt;
    if (i >= frames) extra += speed * c.dt;
    v = c.speed_mean + (v - c.speed_mean) * a_v + c.speed_std * std::sqrt(1.0 - a_v * a_v) * rng.normal();
    w = w * a_w + c.turn_rate_std * std::sqrt(1.0 - a_w * a_w) * rng.normal();
  }
  return path;
}

// Posts on both sides of the path about every post_spacing metres, with jitter along and across it.
std::vector<Post> place_posts(const KittiGeneratorConfig& c, const std::vector<Pose2>& path, Rng& rng) {
  std::vector<Post> posts;
  if (!(c.post_spacing > 0)) return posts;
  double arc = 0, next = rng.uniform(0.0, c.post_spacing);
  for (size_t i = 0; i + 1 < path.size(); ++i) {
    const double step = std::hypot(path[i + 1].x - path[i].x, path[i + 1].y - path[i].y);
    while (next < arc + step) {
      const double f = step > 0 ? (next - arc) / step : 0.0;
      const double px = path[i].x + f * (path[i + 1].x - path[i].x);
      const double py = path[i].y + f * (path[i + 1].y - path[i].y);
      const double th = path[i].theta;
      for (const double side : {1.0, -1.0}) {
        if (rng.uniform() < 0.2) continue;  // gaps, so that the rows are not periodic
        const double offset = side * c.post_offset * rng.uniform(0.7, 1.3);
        const double along = rng.uniform(-0.25, 0.25) * c.post_spacing;
        Post post{px + along * std::cos(th) - offset * std::sin(th),
                  py + along * std::sin(th) + offset * std::cos(th),
                  {0, 0, 0}};
        for (float& ch : post.colour) ch = static_cast<float>(rng.uniform(40.0, 250.0));
        posts.push_back(post);
      }
      next += c.post_spacing;
    }
    arc += step;
  }
  return posts;
}

// Per-pixel ray geometry of the camera, the same for every frame (vehicle frame: forward F, left L, up U;
// camera pitched down by camera_pitch, at camera_height).
struct CameraRays {
  int64_t width = 0, height = 0;
  double focal = 0, cx = 0, cy = 0, cos_pitch = 1, sin_pitch = 0;
  std::vector<uint8_t> ground;            // 1 where the ray hits the ground plane
  std::vector<float> forward, left;       // ground hit relative to the camera (m)
  std::vector<float> depth, distance;     // camera z and Euclidean distance of the hit (m)
  std::vector<float> fade[kOctaves];      // weight of each texture octave (0 where it would alias)
  std::vector<float> elevation, azimuth;  // sky rays: angle above the horizontal, CCW angle from forward
};

CameraRays make_rays(const KittiGeneratorConfig& c, const double cell[kOctaves]) {
  CameraRays r;
  r.width = c.image_width;
  r.height = c.image_height;
  r.focal = 0.5 * static_cast<double>(c.image_width) / std::tan(0.5 * c.horizontal_fov);
  r.cx = 0.5 * static_cast<double>(c.image_width);
  r.cy = 0.5 * static_cast<double>(c.image_height);
  r.cos_pitch = std::cos(c.camera_pitch);
  r.sin_pitch = std::sin(c.camera_pitch);
  const size_t n = static_cast<size_t>(r.width * r.height);
  r.ground.assign(n, 0);
  for (auto* v : {&r.forward, &r.left, &r.depth, &r.distance, &r.elevation, &r.azimuth}) v->assign(n, 0.f);
  for (auto& f : r.fade) f.assign(n, 0.f);
  for (int64_t row = 0; row < r.height; ++row) {
    for (int64_t col = 0; col < r.width; ++col) {
      const size_t at = static_cast<size_t>(row * r.width + col);
      const double a = (static_cast<double>(col) + 0.5 - r.cx) / r.focal;  // camera x (right) per unit z
      const double b = (static_cast<double>(row) + 0.5 - r.cy) / r.focal;  // camera y (down) per unit z
      const double d_f = r.cos_pitch - b * r.sin_pitch, d_l = -a, d_u = -r.sin_pitch - b * r.cos_pitch;
      r.elevation[at] = static_cast<float>(std::atan2(d_u, std::hypot(d_f, d_l)));
      r.azimuth[at] = static_cast<float>(std::atan2(d_l, d_f));
      if (d_u < -1e-6) {
        const double s = c.camera_height / -d_u;  // the ray's camera-z scale at the hit
        r.ground[at] = 1;
        r.forward[at] = static_cast<float>(s * d_f);
        r.left[at] = static_cast<float>(s * d_l);
        r.depth[at] = static_cast<float>(s);
        r.distance[at] = static_cast<float>(s * std::sqrt(a * a + b * b + 1.0));
      }
    }
  }
  // Footprint of a pixel on the ground (m): the larger of the steps to the next row and column.
  for (int64_t row = 0; row < r.height; ++row) {
    for (int64_t col = 0; col < r.width; ++col) {
      const size_t at = static_cast<size_t>(row * r.width + col);
      if (!r.ground[at]) continue;
      const size_t down = static_cast<size_t>(std::min(row + 1, r.height - 1) * r.width + col);
      const size_t up = static_cast<size_t>(std::max<int64_t>(row - 1, 0) * r.width + col);
      const size_t other = down != at ? down : up;
      double footprint = r.distance[at] / r.focal;
      if (r.ground[other]) {
        footprint = std::max(footprint, static_cast<double>(std::hypot(r.forward[other] - r.forward[at],
                                                                       r.left[other] - r.left[at])));
      } else {
        footprint = 1e9;  // the row at the horizon
      }
      for (int k = 0; k < kOctaves; ++k) {
        const double ratio = footprint / cell[k];
        r.fade[k][at] = static_cast<float>(std::clamp((1.0 - ratio) / 0.5, 0.0, 1.0));
      }
    }
  }
  return r;
}

struct Scene {
  uint32_t salt[kOctaves + 2];
  double cell[kOctaves];
  double sun_azimuth;
  std::vector<Post> posts;
};

// Octave weights per channel: different per channel so that R, G and B differ.
constexpr float kWeights[3][kOctaves] = {
    {0.40f, 0.30f, 0.20f, 0.10f}, {0.20f, 0.40f, 0.15f, 0.25f}, {0.30f, 0.15f, 0.35f, 0.20f}};
constexpr float kGroundBase[3] = {38, 46, 30};
constexpr float kGroundRange[3] = {190, 175, 150};

// Renders one frame seen from (cam_x, cam_y, theta) into CHW intensities `rgb` (3 H W, grey levels before
// rounding); textured = false draws the ground without its texture (a uniform road surface).
void render(const KittiGeneratorConfig& c, const CameraRays& r, const Scene& scene, double cam_x,
            double cam_y, double theta, bool textured, std::vector<float>& depth, std::vector<float>& rgb) {
  const double ct = std::cos(theta), st = std::sin(theta);
  const int64_t plane = r.width * r.height;
  const size_t n = static_cast<size_t>(plane);
  rgb.resize(3 * n);
  for (size_t at = 0; at < n; ++at) {
    float col[3];
    if (r.ground[at] && !textured) {
      const float fog = std::exp(-r.distance[at] / static_cast<float>(kFogDistance));
      for (int ch = 0; ch < 3; ++ch) col[ch] = fog * (kGroundBase[ch] + 0.5f * kGroundRange[ch]) + (1 - fog) * kHorizon[ch];
      depth[at] = r.depth[at];
    } else if (r.ground[at]) {
      const double gx = cam_x + r.forward[at] * ct - r.left[at] * st;
      const double gy = cam_y + r.forward[at] * st + r.left[at] * ct;
      float octave[kOctaves];
      for (int k = 0; k < kOctaves; ++k) {
        const float fade = r.fade[k][at];
        octave[k] =
            fade > 0
                ? 0.5f + fade * (value_noise(gx / scene.cell[k], gy / scene.cell[k], scene.salt[k]) - 0.5f)
                : 0.5f;
      }
      const float fog = std::exp(-r.distance[at] / static_cast<float>(kFogDistance));
      for (int ch = 0; ch < 3; ++ch) {
        float v = 0;
        for (int k = 0; k < kOctaves; ++k) v += kWeights[ch][k] * octave[k];
        v = std::clamp(0.5f + 2.6f * (v - 0.5f), 0.0f, 1.0f);  // stretch: a sum of octaves is low in contrast
        col[ch] = fog * (kGroundBase[ch] + kGroundRange[ch] * v) + (1 - fog) * kHorizon[ch];
      }
      depth[at] = r.depth[at];
    } else {
      // Sky: a gradient, a sun glow and a distant mountain skyline, all fixed in world azimuth, so that
      // only the rotation moves them.
      const double az = theta + r.azimuth[at];
      const double e = r.elevation[at];
      float ridge = 0;
      for (const auto& [scale, weight] :
           {std::pair{3.0, 0.5f}, std::pair{9.0, 0.3f}, std::pair{27.0, 0.2f}}) {
        ridge += weight *
                 value_noise(scale * std::cos(az) + 50.0, scale * std::sin(az) + 50.0, scene.salt[kOctaves]);
      }
      const double skyline = 0.01 + 0.09 * ridge;
      if (e < skyline) {
        const float rock = value_noise(40.0 * az, 40.0 * e, scene.salt[kOctaves + 1]);
        const float shade = 0.75f + 0.4f * rock;
        const float m[3] = {104, 116, 128};
        for (int ch = 0; ch < 3; ++ch) col[ch] = 0.75f * (m[ch] * shade) + 0.25f * kHorizon[ch];
      } else {
        const float t = static_cast<float>(std::clamp(e / 0.5, 0.0, 1.0));
        const double sun = wrap_angle(az - scene.sun_azimuth);
        const float glow = static_cast<float>(70.0 * std::exp(-(sun * sun + (e - 0.2) * (e - 0.2)) / 0.03));
        for (int ch = 0; ch < 3; ++ch) col[ch] = kHorizon[ch] + (kZenith[ch] - kHorizon[ch]) * t + glow;
      }
      depth[at] = 1e30f;
    }
    for (int ch = 0; ch < 3; ++ch) rgb[ch * n + at] = col[ch];
  }

  // Posts: billboards facing the camera, far to near, with a depth test and fractional edge coverage.
  struct Visible {
    double depth, u0, u1, v_top, v_bottom;
    const Post* post;
  };
  std::vector<Visible> visible;
  const double h = c.camera_height, hp = c.post_height;
  for (const auto& post : scene.posts) {
    const double dx = post.x - cam_x, dy = post.y - cam_y;
    const double f = dx * ct + dy * st, l = -dx * st + dy * ct;
    const double z_centre = f * r.cos_pitch;
    const double z_base = f * r.cos_pitch + h * r.sin_pitch, z_top = f * r.cos_pitch - (hp - h) * r.sin_pitch;
    if (z_centre < kMinPostDepth || z_base < kMinPostDepth || z_top < kMinPostDepth) continue;
    if (std::hypot(dx, dy) > 3 * kFogDistance) continue;
    const double u = r.cx + r.focal * (-l) / z_centre, half = r.focal * 0.5 * c.post_width / z_centre;
    if (u + half < 0 || u - half > static_cast<double>(r.width)) continue;
    const double v_bottom = r.cy + r.focal * (h * r.cos_pitch - f * r.sin_pitch) / z_base;
    const double v_top = r.cy + r.focal * (-(hp - h) * r.cos_pitch - f * r.sin_pitch) / z_top;
    if (v_bottom < 0 || v_top > static_cast<double>(r.height)) continue;
    visible.push_back({z_centre, u - half, u + half, v_top, v_bottom, &post});
  }
  std::sort(visible.begin(), visible.end(),
            [](const Visible& a, const Visible& b) { return a.depth > b.depth; });
  for (const auto& p : visible) {
    const float fog = std::exp(-static_cast<float>(p.depth) / static_cast<float>(kFogDistance));
    const int64_t c0 = std::max<int64_t>(0, static_cast<int64_t>(std::floor(p.u0)));
    const int64_t c1 = std::min<int64_t>(r.width - 1, static_cast<int64_t>(std::floor(p.u1)));
    const int64_t r0 = std::max<int64_t>(0, static_cast<int64_t>(std::floor(p.v_top)));
    const int64_t r1 = std::min<int64_t>(r.height - 1, static_cast<int64_t>(std::floor(p.v_bottom)));
    for (int64_t row = r0; row <= r1; ++row) {
      const double cov_y = std::min(p.v_bottom, row + 1.0) - std::max(p.v_top, static_cast<double>(row));
      // Height above the ground at this row (linear in the row: close enough for a thin post), in
      // 0.5 m bands so that the post has vertical structure.
      const double z = hp * (p.v_bottom - (row + 0.5)) / std::max(1e-9, p.v_bottom - p.v_top);
      const float band = (static_cast<int64_t>(std::floor(z / 0.5)) % 2 == 0) ? 1.0f : 0.6f;
      for (int64_t colx = c0; colx <= c1; ++colx) {
        const size_t at = static_cast<size_t>(row * r.width + colx);
        if (depth[at] < p.depth) continue;
        const double cov_x = std::min(p.u1, colx + 1.0) - std::max(p.u0, static_cast<double>(colx));
        const float cover = static_cast<float>(std::clamp(cov_x, 0.0, 1.0) * std::clamp(cov_y, 0.0, 1.0));
        if (cover <= 0) continue;
        const double across = ((colx + 0.5) - p.u0) / std::max(1e-9, p.u1 - p.u0);        // 0 left .. 1 right
        const float lit = static_cast<float>(1.0 - 0.35 * std::clamp(across, 0.0, 1.0));  // lit from the left
        for (int ch = 0; ch < 3; ++ch) {
          const float colour = fog * p.post->colour[ch] * band * lit + (1 - fog) * kHorizon[ch];
          rgb[ch * n + at] = cover * colour + (1 - cover) * rgb[ch * n + at];
        }
        if (cover >= 0.5f) depth[at] = static_cast<float>(p.depth);
      }
    }
  }
}

// Frames inside episodes: per frame an episode starts with probability `rate` (not during one, nor on the
// frame right after one) and lasts `length(rng)` frames. (frames) 0/1.
template <class Length>
std::vector<uint8_t> episodes(Rng& rng, int64_t frames, double rate, Length length) {
  std::vector<uint8_t> inside(static_cast<size_t>(frames), 0);
  if (!(rate > 0)) return inside;
  for (int64_t i = 0; i < frames;) {
    if (rng.uniform() < rate) {
      const int64_t n = length(rng);
      for (int64_t k = i; k < std::min(frames, i + n); ++k) inside[static_cast<size_t>(k)] = 1;
      i += n + 1;  // one frame outside before the next episode can start
    } else {
      ++i;
    }
  }
  return inside;
}

// The pose at fractional frame index f of the path (linear between frames; before frame 0 the first segment
// extended backwards).
Pose2 pose_at(const std::vector<Pose2>& path, double f) {
  const int64_t i = std::clamp<int64_t>(static_cast<int64_t>(std::floor(f)), 0, static_cast<int64_t>(path.size()) - 2);
  const double u = f - static_cast<double>(i);
  const Pose2& a = path[static_cast<size_t>(i)];
  const Pose2& b = path[static_cast<size_t>(i + 1)];
  return {a.x + u * (b.x - a.x), a.y + u * (b.y - a.y), a.theta + u * (b.theta - a.theta)};
}

struct Occluder {
  int64_t first_column = 0, columns = 0;
  float colour[3] = {0, 0, 0};
};

}  // namespace

KittiSequenceImages render_kitti_sequence(const KittiGeneratorConfig& c, uint64_t seed, int64_t index) {
  DND_CHECK(index >= 0 && index < static_cast<int64_t>(c.frames.size()), "render_kitti_sequence: sequence ", index,
            " of ", c.frames.size());
  Rng rng(derive_seed(seed, "kitti/sequence", static_cast<uint64_t>(index)));
  const int64_t frames = c.frames[static_cast<size_t>(index)];
  const std::vector<Pose2> path = simulate_path(c, rng, frames);
  Scene scene;
  for (auto& s : scene.salt) s = static_cast<uint32_t>(rng.next());
  for (int k = 0; k < kOctaves; ++k) scene.cell[k] = c.texture_scale * std::pow(2.0, k);
  scene.sun_azimuth = rng.uniform(-kPi, kPi);
  scene.posts = place_posts(c, path, rng);
  const CameraRays rays = make_rays(c, scene.cell);

  // The hard cases, from their own stream: the schedules first, then the per-frame draws in frame order.
  Rng hard(derive_seed(seed, "kitti/hard_cases", static_cast<uint64_t>(index)));
  const auto dropped = episodes(hard, frames, c.drop_rate, [&](Rng& g) {
    return 1 + static_cast<int64_t>(std::floor(g.uniform() * static_cast<double>(c.drop_burst_max)));
  });
  const auto occluded = episodes(hard, frames, c.occluder_rate, [&](Rng&) { return c.occluder_frames; });
  const auto featureless = episodes(hard, frames, c.featureless_rate, [&](Rng&) { return c.featureless_frames; });

  const int64_t h = c.image_height, w = c.image_width, plane = h * w, frame_bytes = 3 * plane;
  KittiSequenceImages out;
  out.image_2 = torch::empty({frames, 3, h, w}, torch::kUInt8);
  out.image_3 = torch::empty({frames, 3, h, w}, torch::kUInt8);
  out.poses = torch::zeros({frames, 12}, torch::kFloat64);
  out.times = torch::empty({frames}, torch::kFloat64);
  out.dropped = torch::zeros({frames}, torch::kBool);
  out.featureless = torch::zeros({frames}, torch::kBool);
  out.occluded_fraction = torch::zeros({frames}, torch::kFloat64);
  out.gain = torch::ones({frames}, torch::kFloat64);
  auto pa = out.poses.accessor<double, 2>();
  auto ta = out.times.accessor<double, 1>();
  std::vector<float> depth(static_cast<size_t>(plane)), rgb, sum;
  const bool blur = c.motion_blur_exposure > 0;
  const int64_t renders = blur ? c.motion_blur_samples : 1;
  Occluder occluder;
  for (int64_t i = 0; i < frames; ++i) {
    const bool drop = i > 0 && dropped[static_cast<size_t>(i)];
    const bool textured = !featureless[static_cast<size_t>(i)];
    const double gain = c.flicker_std > 0 ? std::exp(c.flicker_std * hard.normal()) : 1.0;
    if (occluded[static_cast<size_t>(i)] && (i == 0 || !occluded[static_cast<size_t>(i - 1)])) {
      occluder.columns = std::clamp<int64_t>(std::lround(c.occluder_fraction * static_cast<double>(w)), 1, w);
      occluder.first_column = std::min<int64_t>(w - occluder.columns,
                                                static_cast<int64_t>(hard.uniform() * static_cast<double>(w)));
      for (float& ch : occluder.colour) ch = static_cast<float>(hard.uniform(15.0, 90.0));
    }
    const bool occlude = occluded[static_cast<size_t>(i)];
    for (int camera = 0; camera < 2; ++camera) {
      uint8_t* bytes = (camera == 0 ? out.image_2 : out.image_3).data_ptr<uint8_t>() + i * frame_bytes;
      if (drop) {  // a logging gap: the previous image again
        std::copy(bytes - frame_bytes, bytes, bytes);
        continue;
      }
      sum.assign(static_cast<size_t>(frame_bytes), 0.f);
      for (int64_t k = 0; k < renders; ++k) {
        // Sub-exposure poses from (frame i - exposure/dt) to frame i.
        const double back = blur ? c.motion_blur_exposure / c.dt * static_cast<double>(renders - 1 - k) /
                                       static_cast<double>(renders - 1)
                                 : 0.0;
        const Pose2 p = blur ? pose_at(path, static_cast<double>(i) - back) : path[static_cast<size_t>(i)];
        // image_3: stereo_baseline to the right, i.e. along -left = (sin theta, -cos theta).
        const double side = camera == 0 ? 0.0 : c.stereo_baseline;
        render(c, rays, scene, p.x + side * std::sin(p.theta), p.y - side * std::cos(p.theta), p.theta, textured,
               depth, rgb);
        for (size_t j = 0; j < sum.size(); ++j) sum[j] += rgb[j];
      }
      for (int64_t ch = 0; ch < 3; ++ch) {
        for (int64_t at = 0; at < plane; ++at) {
          const size_t j = static_cast<size_t>(ch * plane + at);
          float v = renders > 1 ? sum[j] / static_cast<float>(renders) : sum[j];
          if (occlude && at % w >= occluder.first_column && at % w < occluder.first_column + occluder.columns)
            v = occluder.colour[ch];
          if (c.flicker_std > 0) v *= static_cast<float>(gain);
          if (c.pixel_noise_std > 0) v += static_cast<float>(c.pixel_noise_std * hard.normal());
          bytes[j] = static_cast<uint8_t>(std::lround(std::clamp(v, 0.0f, 255.0f)));
        }
      }
    }
    // What the written image shows (a dropped frame: the previous one's).
    out.dropped[i] = drop;
    out.featureless[i] = drop ? out.featureless[i - 1].item<bool>() : !textured;
    out.occluded_fraction[i] = drop ? out.occluded_fraction[i - 1].item<double>()
                               : occlude ? static_cast<double>(occluder.columns) / static_cast<double>(w)
                                         : 0.0;
    out.gain[i] = drop ? out.gain[i - 1].item<double>() : gain;
    // KITTI pose of the left camera in frame 0's camera frame (x right, y down, z forward): a yaw by
    // phi = -theta about the camera y axis, translation (-y, 0, x).
    const Pose2& p = path[static_cast<size_t>(i)];
    const double phi = -p.theta;
    const double row[12] = {std::cos(phi),  0, std::sin(phi), -p.y, 0, 1, 0, 0,
                            -std::sin(phi), 0, std::cos(phi), p.x};
    for (int k = 0; k < 12; ++k) pa[i][k] = row[k];
    ta[i] = c.dt * static_cast<double>(i);
  }
  return out;
}

namespace {

// Renders and writes sequence `index`; returns the bytes written.
int64_t generate_sequence(const KittiGeneratorConfig& c, uint64_t seed, const fs::path& root, int64_t index) {
  const KittiSequenceImages s = render_kitti_sequence(c, seed, index);
  const std::string id = fmt::format("{:02d}", index);
  write_kitti_sequence(root.string(), id, s.image_2, s.image_3, s.poses, s.times);
  int64_t bytes = 0;
  for (const auto& entry : fs::recursive_directory_iterator(root / "sequences" / id)) {
    if (entry.is_regular_file()) bytes += static_cast<int64_t>(entry.file_size());
  }
  return bytes + static_cast<int64_t>(fs::file_size(root / "poses" / (id + ".txt")));
}

}  // namespace

KittiGenerationSummary generate_kitti(const KittiGeneratorConfig& c, uint64_t seed,
                                      const std::string& root_dir, int64_t workers, bool overwrite) {
  const auto t0 = std::chrono::steady_clock::now();
  DND_CHECK(!c.frames.empty(), "generate_kitti: kitti.generator.frames is empty");
  DND_CHECK(c.frames.size() <= 100, "generate_kitti: at most 100 sequences (two-digit ids), got ",
            c.frames.size());
  for (size_t i = 0; i < c.frames.size(); ++i) {
    DND_CHECK(c.frames[i] >= 3, "generate_kitti: kitti.generator.frames[", i, "] = ", c.frames[i],
              ", a sequence needs at least 3 frames");
  }
  const fs::path root(root_dir);
  for (const char* sub : {"sequences", "poses"}) {
    const fs::path folder = root / sub;
    if (fs::exists(folder) && !fs::is_empty(folder)) {
      DND_CHECK(
          overwrite, "'", folder.string(),
          "' already holds KITTI data: pass --overwrite to replace it, or choose another kitti.data.dir");
    }
  }
  for (const char* sub : {"sequences", "poses"}) fs::remove_all(root / sub);
  fs::create_directories(root / "sequences");
  fs::create_directories(root / "poses");

  const int64_t count = static_cast<int64_t>(c.frames.size());
  std::atomic<int64_t> bytes{0};
  parallel_for_index(count, workers, [&](int64_t i) { bytes += generate_sequence(c, seed, root, i); });

  KittiGenerationSummary s;
  s.sequences = count;
  for (int64_t f : c.frames) s.frames += f;
  s.bytes = static_cast<double>(bytes.load());
  s.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return s;
}

}  // namespace dnd::datasets
