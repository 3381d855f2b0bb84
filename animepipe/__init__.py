"""animepipe: expressive speech-driven facial animation (Cao et al., ACM TOG 2005)."""

__version__ = "0.1.0"
