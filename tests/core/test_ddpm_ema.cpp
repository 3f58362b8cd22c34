#include "tests/test_support.h"

#include <torch/torch.h>

#include <cmath>

#include "src/core/ddpm_scheduler.h"
#include "src/core/ema.h"
#include "src/core/lr_schedule.h"

using dnd::DdpmScheduler;
using dnd::DiffusionConfig;

namespace {

DdpmScheduler make_scheduler(int64_t k, const std::string& schedule = "squaredcos_cap_v2") {
  DiffusionConfig c;
  c.num_steps = k;
  c.beta_schedule = schedule;
  return DdpmScheduler(c);
}

void check_values(const torch::Tensor& actual, const std::vector<double>& expected, double tolerance) {
  REQUIRE(actual.numel() == static_cast<int64_t>(expected.size()));
  for (size_t i = 0; i < expected.size(); ++i) {
    INFO("index " << i);
    CHECK(actual[static_cast<int64_t>(i)].item<double>() == Approx(expected[i]).margin(tolerance));
  }
}

}  // namespace

TEST_CASE("ddpm scheduler: schedule values, noising and the reverse step", "[ddpm]") {
  SECTION("K=10 betas, alphas_cumprod and sigmas equal diffusers 0.11 squaredcos_cap_v2") {
    const auto s = make_scheduler(10);
    check_values(
        s.betas(),
        {0.027907, 0.075494, 0.124396, 0.177190, 0.237282, 0.309883, 0.404003, 0.536998, 0.743829, 0.999},
        1e-5);
    check_values(
        s.alphas_cumprod(),
        {0.97209, 0.89871, 0.78691, 0.64748, 0.49384, 0.34081, 0.20312, 0.094046, 0.024092, 2.409e-5}, 1e-5);
    // The reference values of sigma have 4 decimals (so +-5e-5); the closed form from its betas is checked to
    // 1e-5.
    const std::vector<double> sigma4 = {0.1442, 0.2432, 0.3273, 0.4065, 0.4878,
                                        0.5781, 0.6873, 0.8310, 0.9874};
    const std::vector<double> betas = {0.027907, 0.075494, 0.124396, 0.177190, 0.237282,
                                       0.309883, 0.404003, 0.536998, 0.743829, 0.999};
    double abar_prev = 1.0 - betas[0];
    CHECK(s.sigma(0) == 0.0);
    for (int64_t k = 1; k < 10; ++k) {
      INFO("k = " << k);
      const double abar = abar_prev * (1.0 - betas[static_cast<size_t>(k)]);
      const double closed = std::sqrt((1.0 - abar_prev) / (1.0 - abar) * betas[static_cast<size_t>(k)]);
      CHECK(s.sigma(k) == Approx(closed).margin(1e-5));
      CHECK(s.sigma(k) == Approx(sigma4[static_cast<size_t>(k - 1)]).margin(5e-5));
      abar_prev = abar;
    }
  }

  SECTION("K=5 betas and alphas_cumprod") {
    const auto s = make_scheduler(5);
    check_values(s.betas(), {0.101294, 0.279544, 0.473635, 0.724052, 0.999}, 1e-5);
    check_values(s.alphas_cumprod(), {0.89871, 0.64748, 0.34081, 0.094046, 9.40e-5}, 1e-5);
  }

  SECTION("linear schedule runs from beta_start to beta_end") {
    const auto s = make_scheduler(4, "linear");
    check_values(s.betas(), {1e-4, 1e-4 + (0.02 - 1e-4) / 3, 1e-4 + 2 * (0.02 - 1e-4) / 3, 0.02}, 1e-7);
  }

  SECTION("add_noise is sqrt(abar_k) x0 + sqrt(1 - abar_k) eps per sample") {
    const auto s = make_scheduler(10);
    const auto x0 = torch::tensor({0.5f, -0.25f}).view({2, 1, 1});
    const auto eps = torch::tensor({1.0f, 2.0f}).view({2, 1, 1});
    const auto noisy = s.add_noise(x0, eps, torch::tensor({0, 9}, torch::kInt64));
    const double a0 = s.alphas_cumprod()[0].item<double>(), a9 = s.alphas_cumprod()[9].item<double>();
    CHECK(noisy[0].item<double>() == Approx(std::sqrt(a0) * 0.5 + std::sqrt(1 - a0) * 1.0).margin(1e-6));
    CHECK(noisy[1].item<double>() == Approx(std::sqrt(a9) * -0.25 + std::sqrt(1 - a9) * 2.0).margin(1e-6));
  }

  SECTION("one reverse step equals the hand-computed value") {
    // K=10, k=3, x=0.5, eps=0.2, z=-1, with abar_3 = 0.6474782, abar_2 = 0.7869105 (float32 values):
    //   x0   = (0.5 - sqrt(1 - abar_3) * 0.2) / sqrt(abar_3)                       = 0.4738060
    //   mean = sqrt(abar_2) beta_3 / (1 - abar_3) x0 + sqrt(alpha_3)(1 - abar_2)/(1 - abar_3) x = 0.4854139
    //   sigma_3 = sqrt((1 - abar_2)/(1 - abar_3) beta_3)                            = 0.3272706
    //   x_2  = mean + sigma_3 * z                                                   = 0.1581433
    const auto s = make_scheduler(10);
    const auto x = torch::full({1, 1, 1}, 0.5), eps = torch::full({1, 1, 1}, 0.2),
               z = torch::full({1, 1, 1}, -1.0);
    CHECK(s.predict_x0(eps, 3, x).item<double>() == Approx(0.4738060).margin(1e-6));
    CHECK(s.step(eps, 3, x, z).item<double>() == Approx(0.1581433).margin(1e-6));
    CHECK(s.sigma(3) == Approx(0.3272706).margin(1e-6));
  }

  SECTION("x0 is clipped, and the last step returns the clipped x0 without noise") {
    const auto s = make_scheduler(10);
    const auto x = torch::full({1, 1, 1}, 3.0), eps = torch::zeros({1, 1, 1});
    CHECK(s.predict_x0(eps, 5, x).item<double>() == 1.0);
    CHECK(s.step(eps, 0, x, torch::Tensor()).item<double>() == 1.0);
    CHECK(s.step(eps, 0, -x, torch::Tensor()).item<double>() == -1.0);
  }

  SECTION("ddim: the hand-computed step without noise, and an exact predictor's pass ends on its point") {
    // K=10, k=3, x=0.5, eps=0.2 (x0 = 0.4738060 as above, not clipped, so eps is kept):
    //   x_2 = sqrt(abar_2) x0 + sqrt(1 - abar_2) eps = 0.5126270, whatever noise is passed.
    DiffusionConfig c;
    c.sampler = "ddim";
    const DdpmScheduler s(c);
    CHECK_FALSE(s.adds_noise());
    CHECK(make_scheduler(10).adds_noise());
    const auto x = torch::full({1, 1, 1}, 0.5), eps = torch::full({1, 1, 1}, 0.2);
    CHECK(s.step(eps, 3, x, torch::full({1, 1, 1}, -1.0)).item<double>() == Approx(0.5126270).margin(1e-6));
    CHECK(s.step(eps, 3, x, torch::Tensor()).item<double>() == Approx(0.5126270).margin(1e-6));
    // The noise predictor that is exact for the point mass x0 = c: eps(x, k) = (x - sqrt(abar_k) c) / sqrt(1 -
    // abar_k). DDIM's pass from any x_K stays on the line through c and ends on c; DDPM's ends there too only
    // because its last step returns x0, after noisy intermediate steps.
    const auto point = torch::tensor({0.3, -0.7}).view({1, 1, 2});
    for (const double start : {-2.0, 0.1, 1.5}) {
      auto sample = torch::full({1, 1, 2}, start);
      for (int64_t k = 9; k >= 0; --k) {
        const double abar = s.alphas_cumprod()[k].item<double>();
        const auto predicted = (sample - std::sqrt(abar) * point) / std::sqrt(1 - abar);
        const auto next = s.step(predicted, k, sample, torch::Tensor());
        if (k > 0) {  // on the line: x_{k-1} = sqrt(abar_{k-1}) c + sqrt(1 - abar_{k-1}) eps_K
          const double abar_prev = s.alphas_cumprod()[k - 1].item<double>();
          const auto eps_start = (torch::full({1, 1, 2}, start) - std::sqrt(s.alphas_cumprod()[9].item<double>()) *
                                  point) / std::sqrt(1 - s.alphas_cumprod()[9].item<double>());
          CHECK(torch::allclose(next, std::sqrt(abar_prev) * point + std::sqrt(1 - abar_prev) * eps_start, 0,
                                1e-4));
        }
        sample = next;
      }
      CHECK(torch::allclose(sample, point, 0, 1e-4));
    }
    // Where x0 is clipped, eps is re-derived from the clipped x0 (x = 3, eps = 0, k = 5: x0 = 1).
    const double abar5 = s.alphas_cumprod()[5].item<double>(), abar4 = s.alphas_cumprod()[4].item<double>();
    const double eps_clipped = (3.0 - std::sqrt(abar5)) / std::sqrt(1 - abar5);
    CHECK(s.step(torch::zeros({1, 1, 1}), 5, torch::full({1, 1, 1}, 3.0), torch::Tensor()).item<double>() ==
          Approx(std::sqrt(abar4) + std::sqrt(1 - abar4) * eps_clipped).margin(1e-5));
  }

  SECTION("the step's loop over plain CPU floats equals LibTorch's ops to the bit") {
    // Without autograd, float32 contiguous CPU tensors take one loop; with a gradient to record, the ops.
    // Shapes that LibTorch's kernels run vectorised (16, 400 values) and with a scalar tail (15); values
    // up to 3 so that x0 is clipped.
    for (const bool clip : {true, false}) {
      DiffusionConfig c;
      c.clip_sample = clip;
      const DdpmScheduler s(c);
      for (const auto& shape : {std::vector<int64_t>{1, 4, 4}, {3, 5, 1}, {50, 4, 2}}) {
        const auto x = 3 * torch::randn(shape), eps = torch::randn(shape), z = torch::randn(shape);
        for (const int64_t k : {int64_t{0}, int64_t{1}, int64_t{5}, s.num_steps() - 1}) {
          INFO("clip " << clip << ", " << x.numel() << " values, k " << k);
          const auto noise = k > 0 ? z : torch::Tensor();
          const auto fast = s.step(eps, k, x, noise);
          // A transposed view, as the U-Net snapshot returns its prediction, takes the loop too.
          const auto from_view = s.step(eps.transpose(0, 2).contiguous().transpose(0, 2), k, x, noise);
          torch::AutoGradMode with_grad(true);
          const auto tracked = s.step(eps.clone().requires_grad_(), k, x, noise);
          REQUIRE(tracked.requires_grad());
          CHECK(torch::equal(fast, tracked.detach()));
          CHECK(torch::equal(from_view, fast));
        }
      }
    }
  }

  SECTION("the step is differentiable: d x_{k-1} / d eps is the closed-form coefficient") {
    const auto s = make_scheduler(10);
    const auto eps = torch::full({1, 1, 1}, 0.2, torch::requires_grad());
    const auto x = torch::full({1, 1, 1}, 0.5, torch::requires_grad());
    s.step(eps, 3, x, torch::full({1, 1, 1}, -1.0)).sum().backward();
    const double abar = s.alphas_cumprod()[3].item<double>(),
                 abar_prev = s.alphas_cumprod()[2].item<double>();
    const double beta = 1 - abar / abar_prev;
    const double x0_coeff = std::sqrt(abar_prev) * beta / (1 - abar);
    CHECK(eps.grad().item<double>() ==
          Approx(-x0_coeff * std::sqrt(1 - abar) / std::sqrt(abar)).margin(1e-6));
    const double sample_coeff = std::sqrt(abar / abar_prev) * (1 - abar_prev) / (1 - abar);
    CHECK(x.grad().item<double>() == Approx(x0_coeff / std::sqrt(abar) + sample_coeff).margin(1e-6));
  }
}

TEST_CASE("ema decay schedule and averaging, warm-up cosine learning rate", "[ema]") {
  SECTION("decay at steps 0, 1, 2, 10, 1000 equals the closed form 1 - (1 + (n - 1))^-0.75") {
    const dnd::EmaConfig c;  // power 0.75, max 0.9999
    CHECK(dnd::Ema::decay_at(c, 0) == 0.0);
    CHECK(dnd::Ema::decay_at(c, 1) == 0.0);
    CHECK(dnd::Ema::decay_at(c, 2) == Approx(1 - std::pow(2.0, -0.75)).margin(1e-12));        // 0.405396
    CHECK(dnd::Ema::decay_at(c, 10) == Approx(1 - std::pow(10.0, -0.75)).margin(1e-12));      // 0.822172
    CHECK(dnd::Ema::decay_at(c, 1000) == Approx(1 - std::pow(1000.0, -0.75)).margin(1e-12));  // 0.994377
    CHECK(dnd::Ema::decay_at(c, 2) == Approx(0.405396).margin(1e-6));
    CHECK(dnd::Ema::decay_at(c, 100000000) == 0.9999);  // capped
  }

  SECTION("update averages parameters with the decay of its step") {
    torch::nn::Linear lin(2, 1);
    dnd::Ema ema(dnd::EmaConfig{}, *lin);
    torch::NoGradGuard no_grad;
    lin->weight.fill_(1.0);
    ema.update(*lin);  // step 0: decay 0 -> copy
    CHECK(ema.weights().at("weight")[0][0].item<double>() == 1.0);
    ema.update(*lin);  // step 1: decay 0
    lin->weight.fill_(3.0);
    ema.update(*lin);  // step 2: decay d = 1 - 2^-0.75: d * 1 + (1 - d) * 3
    const double d = 1 - std::pow(2.0, -0.75);
    CHECK(ema.weights().at("weight")[0][0].item<double>() == Approx(d * 1 + (1 - d) * 3).margin(1e-6));
    torch::nn::Linear other(2, 1);
    ema.copy_to(*other);
    CHECK(other->weight[0][1].item<double>() == Approx(d * 1 + (1 - d) * 3).margin(1e-6));
  }

  SECTION("warm-up then cosine to zero") {
    CHECK(dnd::warmup_cosine_lr(1.0, 0, 4, 104) == Approx(0.25));
    CHECK(dnd::warmup_cosine_lr(1.0, 3, 4, 104) == Approx(1.0));
    CHECK(dnd::warmup_cosine_lr(1.0, 4, 4, 104) == Approx(1.0));
    CHECK(dnd::warmup_cosine_lr(1.0, 54, 4, 104) == Approx(0.5));
    CHECK(dnd::warmup_cosine_lr(1.0, 104, 4, 104) == Approx(0.0).margin(1e-12));
    CHECK(dnd::warmup_cosine_lr(2.0, 0, 0, 10) == Approx(2.0));
  }
}
