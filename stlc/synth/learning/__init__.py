"""Learning the controller: datasets of satisfying trajectories (``dataset``), the LSTM, its
training and the RNN+CBF controller (``rnn``, with ``rnn_jit`` and the guard's look-ahead
``lookahead_jit``), and the pipeline with DAgger and evaluation (``pipeline``)."""
