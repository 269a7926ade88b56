"""Zero-order-hold discretisation of the two-mass flexible system of configs/linear.toml.

States x = [p1, p2, v1, v2] (motor and load position [m] and velocity [m/s]), force u [N] on
the motor mass; a spring k and damper c couple the masses, viscous friction b to ground on
each. x' = F x + G u; A = exp(F h), B = ∫₀ʰ exp(F s) ds G, from the exponential of the
augmented matrix [[F, G], [0, 0]] h (scaling and squaring of its Taylor series). Pure Python,
prints the TOML rows.
"""

M1, M2, K, C, B_FRICTION, H = 1.0, 1.0, 4.0, 0.2, 0.1, 0.05


def matmul(a, b):
    return [[sum(a[i][k] * b[k][j] for k in range(len(b))) for j in range(len(b[0]))] for i in range(len(a))]


def expm(m):
    n = len(m)
    norm = max(sum(abs(v) for v in row) for row in m)
    s = 0
    while norm > 0.5:
        norm /= 2
        s += 1
    a = [[v / 2**s for v in row] for row in m]
    result = [[float(i == j) for j in range(n)] for i in range(n)]
    term = [row[:] for row in result]
    for k in range(1, 30):
        term = [[v / k for v in row] for row in matmul(term, a)]
        result = [[result[i][j] + term[i][j] for j in range(n)] for i in range(n)]
    for _ in range(s):
        result = matmul(result, result)
    return result


F = [
    [0, 0, 1, 0],
    [0, 0, 0, 1],
    [-K / M1, K / M1, -(C + B_FRICTION) / M1, C / M1],
    [K / M2, -K / M2, C / M2, -(C + B_FRICTION) / M2],
]
G = [[0], [0], [1 / M1], [0]]
aug = [[*F[i], G[i][0]] for i in range(4)] + [[0.0] * 5]
E = expm([[v * H for v in row] for row in aug])
A = [row[:4] for row in E[:4]]
B = [[row[4]] for row in E[:4]]
fmt = lambda rows: "[" + ", ".join("[" + ", ".join(f"{v:.12g}" for v in r) + "]" for r in rows) + "]"
print("A =", fmt(A))
print("B =", fmt(B))
