"""Offline RL: datasets in Minari's format, offline learners trained on them, experts from data.

- ``dataset``: the Minari on-disk format (HDF5 episodes + ``metadata.json``) written and read
  with h5py, the checks that refuse a bad dataset, flattening to transitions, combining datasets.
- ``collect``: collecting a dataset with the MJX env vmapped (random, an expert bundle, a run's
  policy, a SAC run's replay buffer; action noise; D4RL-style mixes) — ``pbrl dataset``.
- ``base``: what an offline learner's program shares (minibatches of a dataset passed as an
  argument, chunks, evaluation in the env) and the table of offline learners.
- ``iql``: IQL (expectile value, advantage-weighted actor) and BC (IQL with β = 0).
- ``prefs``: offline preference labels (segment pairs of a dataset labelled by the B-Pref
  teachers, saved beside the dataset and reloaded) and the offline-PbRL losses: Bradley–Terry,
  IPL's implicit-reward loss, CPL's loss.
- ``label``: a person labels a dataset's segment pairs in the browser (``pbrl label --dataset``:
  the human path's page and SQLite store, videos from the dataset's render states), saved as a
  ``prefs`` labels file (teacher ``human``).
- ``pt``: PT-style offline PbRL: the Bradley–Terry reward ensemble fitted on the labels, then IQL.
- ``ptx``: Preference Transformer proper: a causal transformer with PT's preference attention
  fitted on the labels, every transition relabelled from its window of past steps, then IQL.
- ``ipl``: IPL: IQL with the preference loss on the implied reward Q − γV, no reward model.
- ``cpl``: CPL: the contrastive policy loss on α Σ γᵗ log π, BC-regularised; no reward, no RL.
- ``train``: host side: training seeds × traced hyperparameters in one program, exporting an
  expert bundle (``pbrl expert --offline DATASET``).

Offline learners have their own table (``base.register_offline_learner``), next to the online
one (``learners.register_learner``): an online ``Program`` owns its data in its train state; an
offline one takes the dataset as an argument shared by every vmapped run (``base`` says why).
"""
