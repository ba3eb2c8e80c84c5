"""Learning algorithms, one module each, behind one small interface that mtorch/train.py knows.

An algorithm is built from its config, the training env and the actor it trains; ``start()``
builds what must come after a resume (the collector); ``step()`` runs one iteration and returns
its ``train/…`` metrics; ``frames`` counts the frames it consumed; ``done()`` says whether its
budget is spent; ``state_dict()`` / ``load_state_dict()`` make a resumed run continue exactly;
``close()`` releases the collector.
"""
