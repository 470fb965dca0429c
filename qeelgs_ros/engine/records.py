"""
The JSON record of a result: one function for ``qeelgs`` offline, ``qeelgs query`` and the node.

The offline and online commands print the same keys with the same values, so
the two can be diffed: sampled-data keys without a value (no sample time configured) and an
empty ``reason`` are left out.
"""

__all__ = ['energy_record', 'FEEDBACK_KEYS', 'FEEDBACK_SAMPLED_KEYS', 'feedback_fields',
           'REASON_KEYS', 'SAMPLED_KEYS', 'SAMPLED_REASON', 'sampled_note', 'tidy_record']

#: Record keys left out when their value is None (no sample time).
SAMPLED_KEYS = ('sample_time', 'steps', 'e_min_zoh', 'e_min_discrete', 'r2_zoh', 'r2_discrete',
                'rel_error_estimate_zoh', 'rel_error_estimate_discrete')
#: Closed-loop keys of an energy record, last and in this order (from ``Solver.feedback``).
FEEDBACK_KEYS = ('e_min_feedback', 'e_min_feedback_error', 'e_min_feedback_zoh',
                 'e_min_feedback_zoh_grid_error', 'e_min_feedback_discrete',
                 'e_min_feedback_discrete_grid_error', 'kl_floor', 'kappa_min', 'kappa_max',
                 'feedback_ratio')
#: Those of them that need a sample time: left out when absent (the note names the others).
FEEDBACK_SAMPLED_KEYS = FEEDBACK_KEYS[2:6]
#: Explanations left out when empty (nothing to explain).
REASON_KEYS = ('reason', 'sampled_reason', 'feedback_reason')


#: Start of the ``reason`` given when sampled-data figures are absent.
SAMPLED_REASON = 'sampled-data figures absent'


def tidy_record(record):
    """
    Drop the sampled-data keys whose value is None and empty reasons; return it.

    When sampled-data figures were dropped from an answer that has no reason
    of its own, ``reason`` says which and why (the engine's ``sampled_reason``,
    or: no sample time, or a horizon that is not a multiple of it); an
    infeasible answer keeps its reason, which also explains the missing figures.
    """
    absent = [key for key in SAMPLED_KEYS if key in record and record[key] is None]
    for key in absent:
        del record[key]
    if absent and not record.get('reason'):
        why = record.get('sampled_reason') or (
            'no sample time is configured or given, or the horizon '
            f'{record.get("horizon")!r} is not an integer multiple of it')
        figures = [key for key in absent if not key.startswith('rel_error_estimate')]
        record['reason'] = f'{SAMPLED_REASON} ({", ".join(figures)}): {why}'
    for key in REASON_KEYS:
        if key in record and not record[key]:
            del record[key]
    return record


def feedback_fields(result):
    """
    Return the :data:`FEEDBACK_KEYS` of a ``FeedbackResult`` as a dict, in their order.

    The sampled ones (:data:`FEEDBACK_SAMPLED_KEYS`) are left out when they have
    no value (no sample time); an infinite or undefined number is None.
    """
    record = result.to_dict()
    return {key: record[key] for key in FEEDBACK_KEYS
            if record[key] is not None or key not in FEEDBACK_SAMPLED_KEYS}


def energy_record(energy, feedback):
    """
    Return the tidy record of ``qeelgs energy``: the open-loop answer, then the closed loop.

    Parameters
    ----------
    energy : EnergyResult
        ``Solver.min_energy``; its keys keep their order.
    feedback : FeedbackResult or str or None
        ``Solver.feedback(...).result``, whose :func:`feedback_fields` follow; or,
        when the closed loop was refused, the reason (``feedback_reason``); None:
        not asked (``--open-loop``).

    """
    record = energy.to_dict()
    if feedback is None:
        pass
    elif isinstance(feedback, str):
        record['feedback_reason'] = feedback
    else:
        record.update(feedback_fields(feedback))
    return tidy_record(record)


def sampled_note(record):
    """Return whether ``record``'s reason is only the note on absent sampled-data figures."""
    return str(record.get('reason', '')).startswith(SAMPLED_REASON)
