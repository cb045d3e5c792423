"""Domain locks: one holder per domain across processes, released when the holder ends."""
import subprocess
import sys

import pytest

from wmr_common.ros_domain import (AUTOMATIC_DOMAIN_IDS, LOCK_DIR_ENV, DomainBusyError, check_domain_id,
                                   claim_domain)

HOLD = ('import sys, time; from wmr_common.ros_domain import claim_domain; '
        'lock = claim_domain({domain}); print(lock.domain_id, flush=True); sys.stdin.read()')


@pytest.fixture(autouse=True)
def private_lock_dir(tmp_path, monkeypatch):
    monkeypatch.setenv(LOCK_DIR_ENV, str(tmp_path / 'locks'))


def hold_in_other_process(domain=None):
    process = subprocess.Popen([sys.executable, '-c', HOLD.format(domain=domain)], stdin=subprocess.PIPE,
                               stdout=subprocess.PIPE, text=True)
    return process, int(process.stdout.readline())


def test_a_domain_held_by_another_process_is_refused_until_that_process_ends():
    process, domain = hold_in_other_process(40)
    try:
        with pytest.raises(DomainBusyError, match=f'domain 40 is taken by another run \\(pid {process.pid}\\)'):
            claim_domain(40)
        with claim_domain() as automatic:             # an automatic choice skips it
            assert automatic.domain_id != 40 and automatic.domain_id in AUTOMATIC_DOMAIN_IDS
    finally:
        process.stdin.close()
        process.wait(timeout=30)
    claim_domain(40).release()                      # the kernel dropped the lock with the process


def test_two_automatic_claims_get_different_domains_and_a_released_one_is_free_again():
    process, theirs = hold_in_other_process()
    try:
        with claim_domain() as mine:
            assert mine.domain_id != theirs
            with pytest.raises(DomainBusyError):     # within one process too: one holder per domain
                claim_domain(mine.domain_id)
        claim_domain(mine.domain_id).release()
    finally:
        process.stdin.close()
        process.wait(timeout=30)


def test_an_automatic_claim_avoids_the_ids_it_is_told_to():
    with claim_domain() as first:
        pass
    with claim_domain(avoid=(first.domain_id,)) as second:
        assert second.domain_id != first.domain_id


@pytest.mark.parametrize('bad', [-1, 233, 1.5, True, '3'])
def test_impossible_domain_ids_are_refused(bad):
    with pytest.raises(ValueError, match='0..232'):
        check_domain_id(bad)
