"""The ROS-free parameter table: defaults, conversions and refusals that name the parameter."""

import pytest

from uncal_localizer.localizer_config import (landmark_map, localizer_parameters,
                                              pipeline_config)
from uncal_localizer.parameters import ParameterError, ParameterSpec, resolve


def test_defaults_fill_missing_values():
    params = localizer_parameters({})
    assert params['model'] == 'free'
    assert params['landmarks.ids'] == []
    assert pipeline_config(params).min_inliers == params['min_inliers']


def test_integers_accepted_for_doubles_but_not_the_reverse():
    spec = ParameterSpec('gain', 1.0, 'A gain.', low=0.0, high=10.0)
    assert resolve([spec], {'gain': 2}) == {'gain': 2.0}
    count = ParameterSpec('count', 1, 'A count.', low=0, high=5)
    with pytest.raises(ParameterError, match='count must be a int'):
        resolve([count], {'count': 2.5})


@pytest.mark.parametrize('given, message', [
    ({'model': 'fisheye'}, "model = 'fisheye' is not one of free"),
    ({'min_inliers': 2}, r'min_inliers = 2 is outside \[4, 10000\]'),
    ({'inlier_threshold_px': float('nan')}, 'inlier_threshold_px = nan is outside'),
    ({'landmarks.ids': [1, 2.5]}, r'landmarks.ids\[1\] = 2.5: expected integers'),
    ({'landmarks.positions': 'abc'}, 'landmarks.positions must be a list'),
    ({'image_width': True}, 'image_width must be a int'),
])
def test_bad_values_refused_with_the_parameter_named(given, message):
    with pytest.raises(ParameterError, match=message):
        localizer_parameters(given)


def test_map_built_from_parameters_uses_model_minimum():
    params = localizer_parameters({'landmarks.ids': [1, 2, 3, 4, 5],
                                   'landmarks.positions': [float(v) for v in range(15)],
                                   'map_frame': 'world'})
    with pytest.raises(ValueError, match='6'):
        landmark_map(params)
    params['model'] = 'focal'
    built = landmark_map(params)
    assert built.frame_id == 'world' and len(built) == 5
