"""The commands beside `python run.py`, each `python -m daqn.commands.<name>` (`python run.py --help` lists them):

probe          what each pretraining corpus gives the RPS encoder, without DQN
preexperiment  the paper's classifier pre-experiment (Table I)
random_play    the random policy's and each fixed action's scores: the chance level of a curve
sheet          a contact sheet of an image set
upload         send what runs kept locally while their MLflow store did not answer
"""
