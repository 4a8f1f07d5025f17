"""Regression: the optimised core gives the segments and λ̂ of the code before the speed-up.

The values below were recorded by running the core as of commit c5264b1 (before the batched
segmenter/GLS) on two fixed-seed scenarios of the Novosibirsk network, 12 aircraft for 600 s:
turning traffic (turn_fraction 0.3, 1 % gross errors) and straight clean traffic. Checked: every
accepted segment (aircraft, closing reason, t_start, t_end exactly, plots per radar), the
segmenter's counters, λ̂ of OnlineEstimator (de-rotating, as the node runs) and of
pipeline.estimate (window 400 s, two passes) to 1e-12 relative. With `estimate: ["azimuth_bias"]`
(the paper's model) the core must still give exactly these. The recorded values detect change,
not error: the same runs are also judged against the truth (λ̂ within 3σ of the true λ, σ within
0.95–1.15 of the true-leg oracle, _oracle; measured 1.03–1.11).
"""

from collections import Counter

import numpy as np
import pytest

from _oracle import check_against_truth, true_leg_sigma
from radar_bias_ros.core.estimator import EstimatorSettings, OnlineEstimator
from radar_bias_ros.core.model import PAPER
from radar_bias_ros.core.network import Network, Radar
from radar_bias_ros.core.pipeline import estimate
from radar_bias_ros.core.simulator import Scenario, scan_batches, simulate

SITES_KM = [(0.0, 0.0, 5.0), (1.0, -2.0, 5.0), (225.0, 33.0, 10.0), (25.0, 380.0, 10.0)]
BIAS = np.radians([0.3, -0.2, 0.25, -0.35])
T0 = 1.7e9  # Scenario.t0

TURNING_SEGMENTS = [  # (target, reason, t_start - T0, t_end - T0, plots per radar)
    ('5E01D2', 'direction_change', 0.48927903175354004, 44.678467988967896, [9, 9, 5, 4]),
    ('5E01D2', 'direction_change', 45.244632720947266, 89.43161821365356, [8, 9, 4, 5]),
    ('86B229', 'range_change', 2.5015435218811035, 102.68892574310303, [20, 20, 11, 10]),
    ('9A9271', 'direction_change', 3.5473484992980957, 99.87290906906128, [20, 20, 10, 10]),
    ('05199C', 'range_change', 2.940109968185425, 109.69870471954346, [22, 22, 11, 11]),
    ('5E01D2', 'direction_change', 89.99206852912903, 140.72648930549622, [10, 11, 6, 5]),
    ('DE5132', 'manoeuvre', 0.24343252182006836, 105.86357545852661, [20, 22, 10, 10]),
    ('A183EA', 'manoeuvre', 1.3019590377807617, 68.8179497718811, [13, 14, 7, 7]),
    ('A183EA', 'range_change', 108.80363392829895, 166.51682567596436, [11, 12, 6, 6]),
    ('86B229', 'range_change', 102.81878972053528, 182.6380763053894, [16, 16, 8, 8]),
    ('8A0AA3', 'manoeuvre', 138.4368553161621, 168.44750905036926, [7, 6, 3, 3]),
    ('6B8357', 'manoeuvre', 2.086470603942871, 69.62520480155945, [14, 14, 7, 7]),
    ('6B8357', 'range_change', 99.60788750648499, 229.5002944469452, [25, 27, 13, 13]),
    ('9A9271', 'range_change', 169.22531700134277, 229.8142111301422, [13, 13, 6, 1]),
    ('438B48', 'manoeuvre', 2.82614803314209, 135.07195949554443, [27, 27, 14, 14]),
    ('438B48', 'direction_change', 172.72457242012024, 234.26320695877075, [13, 13, 7, 6]),
    ('05199C', 'range_change', 112.93714547157288, 249.59430313110352, [28, 28, 14, 14]),
    ('DE5132', 'direction_change', 154.54302263259888, 280.0302107334137, [26, 26, 11, 13]),
    ('A183EA', 'range_change', 168.25752425193787, 286.42583894729614, [24, 24, 12, 12]),
    ('5E01D2', 'direction_change', 239.17097520828247, 290.68557929992676, [11, 11, 6, 5]),
    ('2B62AD', 'manoeuvre', 3.3547463417053223, 189.50386476516724, [37, 38, 19, 19]),
    ('5C05BB', 'manoeuvre', 2.9283676147460938, 205.39427709579468, [41, 39, 21, 21]),
    ('8A0AA3', 'direction_change', 218.46221041679382, 302.7503659725189, [17, 17, 9, 8]),
    ('96A6DC', 'manoeuvre', 2.2838001251220703, 139.1575849056244, [27, 27, 14, 14]),
    ('96A6DC', 'duration', 199.17646384239197, 299.12363839149475, [20, 21, 10, 10]),
    ('5E01D2', 'direction_change', 294.3400390148163, 346.3282997608185, [11, 11, 5, 6]),
    ('86B229', 'range_change', 322.7000551223755, 359.0632789134979, [8, 8, 3, 4]),
    ('9A9271', 'range_change', 233.0851697921753, 359.7668011188507, [26, 25, 13, 13]),
    ('5E01D2', 'direction_change', 349.58166575431824, 390.54018902778625, [9, 9, 5, 4]),
    ('8A0AA3', 'direction_change', 302.7877013683319, 392.7460834980011, [18, 18, 9, 9]),
    ('86B229', 'range_change', 362.59568977355957, 409.07267665863037, [10, 10, 5, 5]),
    ('438B48', 'direction_change', 235.2906687259674, 424.14352917671204, [38, 38, 19, 19]),
    ('5E01D2', 'direction_change', 399.85525846481323, 436.35169076919556, [8, 8, 4, 4]),
    ('96A6DC', 'range_change', 302.40486884117126, 444.057156085968, [29, 28, 15, 14]),
    ('DE5132', 'range_change', 389.9371426105499, 469.92755341529846, [15, 17, 8, 8]),
    ('8A0AA3', 'direction_change', 393.30324053764343, 483.51310324668884, [18, 18, 9, 9]),
    ('5E01D2', 'direction_change', 440.0751008987427, 490.409868478775, [10, 10, 6, 5]),
    ('6B8357', 'duration', 324.4643380641937, 529.638480424881, [41, 42, 20, 21]),
    ('A183EA', 'range_change', 463.63082361221313, 536.3268144130707, [15, 14, 7, 8]),
    ('05199C', 'duration', 353.99113297462463, 549.6084959506989, [40, 40, 19, 20]),
    ('9A9271', 'direction_change', 459.10173511505127, 589.7442910671234, [27, 27, 13, 13]),
    ('05199C', 'flush', 553.3374116420746, 599.6086928844452, [10, 9, 5, 4]),
    ('2B62AD', 'manoeuvre', 303.8861520290375, 404.65220737457275, [21, 21, 10, 11]),
    ('2B62AD', 'manoeuvre', 458.82577204704285, 499.4521486759186, [9, 9, 4, 4]),
    ('2B62AD', 'flush', 503.155868768692, 599.4748246669769, [20, 19, 10, 10]),
    ('438B48', 'manoeuvre', 425.7970199584961, 465.92769956588745, [8, 8, 3, 5]),
    ('5C05BB', 'manoeuvre', 303.79953241348267, 539.5839354991913, [48, 48, 23, 24]),
    ('6B8357', 'manoeuvre', 532.3011529445648, 562.3220059871674, [6, 6, 4, 3]),
    ('86B229', 'manoeuvre', 412.51930594444275, 452.7315058708191, [8, 8, 5, 5]),
    ('86B229', 'manoeuvre', 518.4714710712433, 583.4502325057983, [14, 13, 7, 7]),
    ('8A0AA3', 'manoeuvre', 483.8247027397156, 514.1398713588715, [6, 7, 3, 4]),
    ('96A6DC', 'flush', 558.4042160511017, 599.0454976558685, [9, 9, 4, 4]),
    ('A183EA', 'flush', 538.7907981872559, 599.4711437225342, [13, 13, 6, 6]),
    ('DE5132', 'flush', 471.1130383014679, 599.9041609764099, [26, 26, 13, 13]),
]
STRAIGHT_SEGMENTS = [  # (target, reason, t_start - T0, t_end - T0, plots per radar)
    ('5E01D2', 'direction_change', 0.48927903175354004, 44.678467988967896, [9, 9, 5, 4]),
    ('5E01D2', 'direction_change', 45.244632720947266, 89.43161821365356, [9, 9, 4, 5]),
    ('86B229', 'range_change', 2.5015435218811035, 102.68892574310303, [20, 20, 11, 10]),
    ('9A9271', 'direction_change', 3.5473484992980957, 99.87290906906128, [20, 20, 10, 10]),
    ('05199C', 'range_change', 2.940109968185425, 109.69870471954346, [22, 22, 11, 11]),
    ('8A0AA3', 'direction_change', 24.026262998580933, 129.04338669776917, [21, 22, 10, 10]),
    ('5E01D2', 'direction_change', 89.99206852912903, 140.72648930549622, [10, 11, 6, 5]),
    ('DE5132', 'manoeuvre', 0.24343252182006836, 100.23451042175293, [20, 21, 10, 10]),
    ('DE5132', 'direction_change', 119.58068203926086, 150.1614637374878, [7, 7, 3, 3]),
    ('A183EA', 'manoeuvre', 1.3019590377807617, 66.56945157051086, [13, 13, 7, 7]),
    ('A183EA', 'range_change', 78.80887150764465, 161.0766875743866, [16, 17, 9, 8]),
    ('86B229', 'range_change', 102.81878972053528, 182.6380763053894, [16, 16, 8, 8]),
    ('8A0AA3', 'range_change', 152.29811596870422, 189.0412402153015, [8, 8, 4, 4]),
    ('9A9271', 'direction_change', 119.87201428413391, 189.837553024292, [14, 15, 7, 7]),
    ('5E01D2', 'direction_change', 174.05098843574524, 210.84012961387634, [8, 8, 4, 4]),
    ('438B48', 'manoeuvre', 2.82614803314209, 124.30700302124023, [25, 25, 13, 12]),
    ('438B48', 'direction_change', 125.05197739601135, 214.28815746307373, [18, 18, 9, 9]),
    ('6B8357', 'manoeuvre', 2.086470603942871, 62.23936605453491, [12, 12, 7, 6]),
    ('6B8357', 'range_change', 79.00478553771973, 219.50352907180786, [29, 29, 14, 14]),
    ('86B229', 'direction_change', 192.63149213790894, 223.4551076889038, [7, 6, 4, 3]),
    ('8A0AA3', 'range_change', 192.33080124855042, 229.0339114665985, [8, 8, 4, 4]),
    ('A183EA', 'range_change', 163.13817429542542, 260.9283788204193, [20, 20, 10, 10]),
    ('86B229', 'direction_change', 223.8786232471466, 274.08884024620056, [10, 11, 5, 5]),
    ('5E01D2', 'range_change', 213.915283203125, 296.35357761383057, [17, 17, 8, 9]),
    ('2B62AD', 'manoeuvre', 3.3547463417053223, 179.50260019302368, [36, 36, 18, 18]),
    ('2B62AD', 'duration', 194.50293517112732, 303.1336283683777, [21, 22, 11, 11]),
    ('5C05BB', 'manoeuvre', 2.9283676147460938, 199.417156457901, [40, 40, 20, 20]),
    ('5C05BB', 'duration', 213.79211163520813, 302.7986443042755, [18, 18, 9, 9]),
    ('96A6DC', 'manoeuvre', 2.2838001251220703, 129.15051865577698, [26, 26, 13, 13]),
    ('96A6DC', 'duration', 143.5395951271057, 299.08430457115173, [32, 32, 15, 16]),
    ('DE5132', 'manoeuvre', 150.41141629219055, 265.9313290119171, [23, 23, 12, 12]),
    ('DE5132', 'direction_change', 279.39886116981506, 309.96716570854187, [7, 7, 3, 3]),
    ('9A9271', 'range_change', 192.52286791801453, 319.7589626312256, [26, 26, 13, 13]),
    ('86B229', 'range_change', 274.3489682674408, 334.10546350479126, [12, 12, 6, 6]),
    ('5E01D2', 'range_change', 298.7179081439972, 391.11915159225464, [19, 19, 10, 9]),
    ('A183EA', 'manoeuvre', 263.0214238166809, 300.8689315319061, [8, 8, 4, 4]),
    ('A183EA', 'direction_change', 312.93548130989075, 400.96096110343933, [18, 18, 9, 9]),
    ('05199C', 'manoeuvre', 112.93714547157288, 232.93521189689636, [24, 24, 13, 12]),
    ('05199C', 'duration', 245.27882766723633, 409.68571877479553, [33, 33, 16, 17]),
    ('438B48', 'direction_change', 215.2877984046936, 424.23583817481995, [42, 42, 20, 21]),
    ('86B229', 'direction_change', 364.8219919204712, 424.0861155986786, [12, 12, 6, 6]),
    ('8A0AA3', 'range_change', 395.2851948738098, 434.0591764450073, [8, 8, 4, 4]),
    ('DE5132', 'direction_change', 310.92124485969543, 449.80665612220764, [28, 28, 14, 14]),
    ('6B8357', 'range_change', 238.87368416786194, 459.3521885871887, [45, 45, 22, 22]),
    ('86B229', 'direction_change', 425.22722363471985, 484.05859780311584, [12, 12, 6, 6]),
    ('A183EA', 'range_change', 403.2695643901825, 486.43404030799866, [17, 17, 8, 9]),
    ('8A0AA3', 'range_change', 452.5332667827606, 504.0554084777832, [11, 11, 6, 5]),
    ('5E01D2', 'range_change', 413.580664396286, 516.2780559062958, [21, 21, 10, 11]),
    ('9A9271', 'manoeuvre', 334.135128736496, 469.6623525619507, [28, 28, 13, 14]),
    ('9A9271', 'range_change', 482.5217173099518, 539.6317648887634, [12, 12, 6, 6]),
    ('86B229', 'direction_change', 485.7323007583618, 544.0301458835602, [12, 12, 6, 6]),
    ('8A0AA3', 'range_change', 505.7904827594757, 584.0481350421906, [16, 16, 8, 8]),
    ('05199C', 'manoeuvre', 413.4069583415985, 529.7370674610138, [24, 24, 12, 12]),
    ('05199C', 'flush', 539.1232581138611, 599.7237074375153, [13, 13, 6, 6]),
    ('2B62AD', 'flush', 333.11153197288513, 599.5466504096985, [54, 54, 27, 27]),
    ('438B48', 'flush', 425.77581572532654, 599.3014001846313, [35, 35, 17, 18]),
    ('5C05BB', 'manoeuvre', 303.8057425022125, 439.44087076187134, [28, 28, 13, 14]),
    ('5C05BB', 'manoeuvre', 454.4421100616455, 575.1715621948242, [24, 25, 12, 13]),
    ('5E01D2', 'manoeuvre', 518.69562292099, 589.3593213558197, [15, 15, 7, 7]),
    ('6B8357', 'flush', 463.73300290107727, 599.3769521713257, [28, 28, 13, 14]),
    ('86B229', 'flush', 562.4472908973694, 599.0496685504913, [8, 8, 4, 4]),
    ('96A6DC', 'manoeuvre', 302.3667826652527, 379.0518136024475, [16, 16, 8, 8]),
    ('96A6DC', 'manoeuvre', 396.20107865333557, 535.9061951637268, [28, 28, 14, 15]),
    ('96A6DC', 'flush', 552.4004714488983, 599.155914068222, [10, 10, 5, 5]),
    ('9A9271', 'flush', 542.3328447341919, 599.6032679080963, [12, 12, 6, 6]),
    ('A183EA', 'manoeuvre', 488.45371079444885, 519.1072902679443, [7, 7, 3, 3]),
    ('A183EA', 'flush', 533.5260186195374, 599.2814199924469, [14, 14, 6, 7]),
    ('DE5132', 'flush', 481.4897117614746, 599.8916907310486, [24, 24, 12, 12]),
]



# Recorded per case: turn fraction, gross-error probability, the accepted segments, λ̂ of
# OnlineEstimator [rad], the segmenter's counters (the same for OnlineEstimator and
# pipeline.estimate: one segmenter over the same plots, so one dict checks both) and
# pipeline.estimate's (λ̂ [rad], segment count, plot count).
CASES = {
    "turning": (0.3, 0.01, TURNING_SEGMENTS,
                [0.005164137448235607, -0.003523194749179893, 0.004346163591621504, -0.006113391776387149],
                dict(accepted=54, direction_change=19, duplicate=0, duration=5, flush=12, manoeuvre=143,
                     out_of_order=0, outlier=30, plots=4319, range_change=22, too_short=147, trimmed=5, used=3004),
                ([0.005229105596545489, -0.0035094181655433362, 0.004367770887521835, -0.006109897947842212],
                 39, 2208)),
    "straight": (0.0, 0.0, STRAIGHT_SEGMENTS,
                 [0.00512394139501729, -0.003521066399427229, 0.004322279898972772, -0.006098344923478096],
                 dict(accepted=68, direction_change=20, duplicate=0, duration=4, flush=12, manoeuvre=51,
                      out_of_order=0, outlier=1, plots=4321, range_change=25, too_short=44, trimmed=1, used=3921),
                 ([0.005152200220774757, -0.003518173344437871, 0.004369732893790655, -0.00607201577161791],
                  49, 2881)),
}


def novosibirsk() -> Network:
    return Network(tuple(Radar(f"R{i + 1}", x * 1e3, y * 1e3, 70.0, 0.0014, p)
                         for i, (x, y, p) in enumerate(SITES_KM)))


@pytest.fixture(scope="module", params=sorted(CASES))
def case(request):
    turn_fraction, gross, *expected = CASES[request.param]
    net = novosibirsk()
    plots, truth = simulate(Scenario(net, BIAS, n_targets=12, duration=600.0, turn_fraction=turn_fraction,
                                 gross_error_probability=gross, seed=31))
    return net, [b for _, b in scan_batches(plots, net)], expected, plots, truth


def test_online_estimator_segments_and_bias_unchanged(case):
    net, batches, (segments, bias, stats, _), plots, truth = case
    est = OnlineEstimator(net, EstimatorSettings(estimate=PAPER))  # the paper's model, as recorded
    closed = [c for b in batches for c in est.add(b)] + est.flush()
    got = [(str(c.target_id), c.reason, c.information.t_start - T0, c.information.t_end - T0,
            [int(n) for n in c.information.plot_count]) for c in closed]
    assert len(got) == len(segments)
    assert got == segments
    assert est.segmenter.stats == Counter(stats)  # zero counts may be absent
    np.testing.assert_allclose(est.solve().azimuth_bias, bias, rtol=1e-12, atol=0.0)
    check_against_truth(est.solve(), BIAS, true_leg_sigma(net, plots, truth, kinds=PAPER))


def test_pipeline_bias_unchanged(case):
    net, batches, (_, _, stats, (bias, segment_count, plot_count)), plots, truth = case
    solution, got_stats = estimate(net, batches, window_length=400.0, iterations=2, estimate=PAPER)
    assert (solution.segment_count, solution.plot_count) == (segment_count, plot_count)
    assert got_stats == Counter(stats)
    np.testing.assert_allclose(solution.azimuth_bias, bias, rtol=1e-12, atol=0.0)
    # the window keeps the segments ending in the last 400 s: the oracle keeps those true legs
    check_against_truth(solution, BIAS, true_leg_sigma(net, plots, truth,
                                                       ended_after=float(plots.time.max()) - 400.0, kinds=PAPER))
