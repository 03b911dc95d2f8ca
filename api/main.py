"""What uvicorn serves: ``uvicorn api.main:app`` (settings from the environment).

The process's entry point, so it is the one place that configures logging
(``create_app`` leaves logging alone: tests build apps too).
"""

from api.app import create_app
from services.logs import configure_logging
from services.settings import get_settings

settings = get_settings()
configure_logging(settings.log_level)
app = create_app(settings)
