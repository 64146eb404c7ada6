"""The physics plane's domain id (pvq_nodes.process.contract.physics_domain_id)."""

import pytest

from pvq_nodes.process.contract import DOMAIN_ID_MAX, physics_domain_id


def test_physics_domain_is_below_the_ephemeral_ports_and_one_to_one_over_the_default_range() -> None:
    ids = [physics_domain_id(d) for d in range(100, 200)]
    assert len(set(ids)) == 100 and physics_domain_id(200) == physics_domain_id(100)
    assert not {physics_domain_id(d) for d in range(DOMAIN_ID_MAX + 1)} & set(range(100, 201))
    assert 7649 + 250 * max(ids) < 32768        # the block of 250 ports of each id below Linux' ephemeral range


def test_physics_domain_differs_from_its_scada_domain_for_every_id() -> None:
    assert all(physics_domain_id(d) != d for d in range(DOMAIN_ID_MAX + 1))


@pytest.mark.parametrize("bad", [-1, DOMAIN_ID_MAX + 1])
def test_physics_domain_of_an_invalid_id_is_refused(bad: int) -> None:
    with pytest.raises(ValueError, match="within 0..232"):
        physics_domain_id(bad)
