// The predicted position drawn as an image: the disk task's image-level fusion (the heatmap enters ViNT as
// one more token). Images are RGB in [0, 1]; only the red channel is non-zero; normalise them like frames.
//
//   centres (B, 2) pixels (x = column, y = row)  ->  (B, 3, S, S) float32 on the centres' device
//   (the soft heatmap keeps a float64 centre's dtype)
#pragma once

#include <torch/types.h>

#include <cstdint>

namespace dnd::models {

// The reference's binary disk: red = 1 at integer pixels (x, y) with (x - cx)^2 + (y - cy)^2 <= radius^2,
// where (cx, cy) is the centre rounded to the nearest pixel (29 pixels for radius 3), clipped to the frame.
// Not differentiable.
torch::Tensor binary_heatmap(const torch::Tensor& centres, int64_t image_size, double radius);

// A differentiable disk for stage 3 (BPTT): red = sigmoid((radius - d) / edge), d the distance of the pixel
// from the unrounded centre, so the image is a smooth function of the centre and gradients reach it.
torch::Tensor soft_heatmap(const torch::Tensor& centres, int64_t image_size, double radius, double edge);

// Stage 3's default: the binary disk in the forward pass (what stages 1-2 and evaluation see) with the soft
// disk's gradient in the backward pass, soft + (binary - soft).detach().
torch::Tensor straight_through_heatmap(const torch::Tensor& centres, int64_t image_size, double radius,
                                       double edge);

}  // namespace dnd::models
