"""Inputs for people who cannot use their hands: EEG go-bit over UDP, speech, switches, LSL markers, the
mouth held open at the spoon.

Each adapter turns what it receives into a ``feedd.commands.Command`` with its source and awaits
``router.submit``; none touches the state machine. Each has ``start()``, ``stop()`` and ``health()``
and publishes its health and refusals as ``EventKind.INPUT`` events.
"""

from feedd.inputs.lsl import LslMarkerInput
from feedd.inputs.mouth_open import MouthOpenInput
from feedd.inputs.scene import SceneObject
from feedd.inputs.settings import InputsConfig, LslConfig, SpeechConfig, SwitchConfig, UdpGoBitConfig
from feedd.inputs.speech import SpeechInput, SpeechOutcome
from feedd.inputs.switch import SwitchInput, SwitchOutcome
from feedd.inputs.udp import UdpGoBitInput

__all__ = [
    "InputsConfig",
    "LslConfig",
    "LslMarkerInput",
    "MouthOpenInput",
    "SceneObject",
    "SpeechConfig",
    "SpeechInput",
    "SpeechOutcome",
    "SwitchConfig",
    "SwitchInput",
    "SwitchOutcome",
    "UdpGoBitConfig",
    "UdpGoBitInput",
]
