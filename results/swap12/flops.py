"""Floating-point operations of one closed-loop step (forward) for N robots, with the paper's
controller sizes (REN n = l = 8, MLP 6N -> 15 -> 20 -> 14 -> 2N): multiply-adds of the REN's
compiled step (src/core/ren/compiled.rs: pre-activations, triangular D11, state update,
output from the updated state) and of the MLP count 2 each; the plant and loss terms are
rough per-agent / per-pair counts (they are small next to the matrices). The backward pass
repeats the same products about twice, so the ratio holds for the training step too."""


def flops(N, n=8, l=8):
    m, p = 4 * N, 2 * N  # REN input (w_hat) and output (delta)
    ren = l * (n + m) + l * (l - 1) // 2 + n * (n + m + l) + p * n + p * (m + l)
    widths = [m + p, 15, 20, 14, p]
    mlp = sum(a * b for a, b in zip(widths, widths[1:]))
    plant = 10 * p  # per axis: spring, damping, drag, base controller, Euler step
    loss = 6 * p + 6 * N * (N - 1) // 2  # tracking, speed, control; collision pairs
    return 2 * (ren + mlp) + plant + loss


if __name__ == "__main__":
    a, b = flops(2), flops(12)
    print(f"N = 2: {a} flops/step, N = 12: {b} flops/step, ratio {b / a:.2f}")
